"""Wheel-fit recovery: predicted versus measured motion on held-out commands, before and after.

Each simulated robot gets its own true wheels (the driver's seeded mismatch and imbalance); the
excitation routine drives it through the physics with the driver's latency, and its poses are
observed as the driver reports them (20 Hz, 0.7 px / 1 degree noise, integer pixels, 3 % lost).
Prints per robot the median |error| of v and psi on held-out commands with the published fit
(before) and with the robot's own fit (after). The bus path is covered by
tests/test_calibrate_wheels.py; this runs the same routine and fit without it, so it is quick.
"""

from __future__ import annotations

import numpy as np

from calibration.wheels import DEFAULT_WHEELS
from calibration.wheels_fit import SETTLE_S, TRIM_S, excitation, fit_wheels, held_out, measure_motion, motion_error
from sim.imperfections import (ImperfectionConfig, draw_wheel_coefficients, draw_wheel_imbalance, latency_steps,
                               observe_pose, packets_lost)
from sim.physics import MaruPhysics

DT = 0.01
REPORT_EVERY = 5  # 20 Hz


def drive(physics: MaruPhysics, segments, imp: ImperfectionConfig, rng: np.random.Generator) -> np.ndarray:
    measured = []
    for seg in segments:
        physics.command(physics.robot_ids[0], seg.right, seg.left)
        rows = []
        steps = int(round(seg.duration / DT))
        for k in range(steps):
            physics.step()
            t = (k + 1) * DT
            if k % REPORT_EVERY or not SETTLE_S <= t <= seg.duration - TRIM_S or packets_lost(imp, rng, 1)[0]:
                continue
            pos, _, heading, _ = physics.snapshot()
            px, deg = observe_pose(imp, rng, pos[0] * 100.0, np.rad2deg(heading[0]))
            rows.append((t, px[0] / 100.0, px[1] / 100.0, np.deg2rad(deg)))
        rows = np.array(rows)
        measured.append(measure_motion(rows[:, 0], rows[:, 1:3], rows[:, 3]) or (np.nan, np.nan))
        physics.command(physics.robot_ids[0], 0, 0)
        for _ in range(30):
            physics.step()
    return np.array(measured)


def main(robots: int = 7, seed: int = 0) -> None:
    imp = ImperfectionConfig()
    rng = np.random.default_rng(seed)
    coeffs = draw_wheel_coefficients(imp, rng, DEFAULT_WHEELS.coeffs, robots)
    imbalance = draw_wheel_imbalance(imp, rng, robots)
    before, after = [], []
    print("robot  true a b c d e                       fit a b c d e                         "
          "held-out |v err| before/after  |psi err| before/after")
    for i in range(robots):
        physics = MaruPhysics([i + 1], coeffs[i : i + 1], imbalance[i : i + 1], latency_steps(imp, DT), DT)
        fit_set, check_set = excitation(), held_out()
        m = drive(physics, fit_set, imp, rng)
        ok = ~np.isnan(m[:, 0])
        right, left = np.array([s.right for s in fit_set]), np.array([s.left for s in fit_set])
        model = fit_wheels(m[ok, 0], m[ok, 1], right[ok], left[ok], i + 1)
        h = drive(physics, check_set, imp, rng)
        good = ~np.isnan(h[:, 0])
        r, l = np.array([s.right for s in check_set])[good], np.array([s.left for s in check_set])[good]
        b = motion_error(DEFAULT_WHEELS, r, l, h[good, 0], h[good, 1])
        a = motion_error(model, r, l, h[good, 0], h[good, 1])
        before.append(b)
        after.append(a)
        true = " ".join(f"{x:6.2f}" for x in coeffs[i]) + f" {imbalance[i]:+.3f}"
        fitted = " ".join(f"{x:6.2f}" for x in model.coeffs) + f" {model.imbalance:+.3f}"
        print(f"{i + 1:5d}  {true}   {fitted}   {b[0]:.4f} / {a[0]:.4f}           {b[1]:.4f} / {a[1]:.4f}")
    before, after = np.array(before), np.array(after)
    print(f"mean held-out |v err|: before {before[:, 0].mean():.4f}, after {after[:, 0].mean():.4f} units/s "
          f"(ratio {after[:, 0].mean() / before[:, 0].mean():.2f}); |psi err|: before {before[:, 1].mean():.4f}, "
          f"after {after[:, 1].mean():.4f} rad/s (ratio {after[:, 1].mean() / before[:, 1].mean():.2f})")


if __name__ == "__main__":
    main()
