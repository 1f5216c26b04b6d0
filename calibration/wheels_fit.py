"""Wheel calibration from measured motion: the excitation routine, per-segment motion, the fit.

A robot drives a short list of constant wheel commands (forward and backward arcs, turns on the
spot, each followed by its mirror so it stays near where it started); from the poses seen during
each segment its actual (v, psi) is measured, and the model `mean = (a + b psi^2) v`,
`diff = (c - d v) psi` with a right/left imbalance e is fitted. With the imbalance the commanded
bytes R, L act as R (1 + e), L (1 - e), and both equations stay linear in (a, b, c, d, e):
`m = a v + b psi^2 v - e h`, `h = c psi - d v psi - e m` (m, h: mean and half-difference of R, L).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.wheels import DEFAULT_WHEELS, WheelModel

SEGMENT_S = 1.2
SETTLE_S = 0.25  # latency and report delay before a segment's motion is measured
TRIM_S = 0.15  # and before its end: a simulation clock followed from afar may run a little ahead
MIN_SAMPLES = 8


@dataclass(frozen=True)
class Segment:
    """One constant wheel command held for `duration` seconds."""

    right: int
    left: int
    duration: float = SEGMENT_S


def _segments(motions: list[tuple[float, float]], model: WheelModel, duration: float) -> list[Segment]:
    """Each (v, psi) through `model` to bytes, followed by its mirror (-v, psi) back along the arc."""
    v = np.array([m[0] for m in motions])
    psi = np.array([m[1] for m in motions])
    both_v, both_psi = np.stack([v, -v], axis=1).ravel(), np.stack([psi, -psi], axis=1).ravel()
    right, left = model.to_bytes(both_v, both_psi)
    return [Segment(int(r), int(l), duration) for r, l in zip(right, left)]


# Wheel speeds stay within |v| + |psi| / 7.5 <= 0.45 of the 0.6 limit, with room for a 30 % mismatch.
FIT_MOTIONS = [(0.4, 0.0), (0.25, 0.0), (0.1, 0.0), (0.1, 2.2), (0.1, -2.2), (0.15, 1.5), (0.3, 1.0),
               (0.3, -1.0), (0.0, 2.0), (0.0, -1.0), (0.25, 0.5), (0.35, -0.5)]
HELD_OUT_MOTIONS = [(0.25, 0.6), (0.1, -1.8), (0.35, 0.3), (0.0, 1.5), (0.2, -1.2), (0.3, 0.0)]


def excitation(model: WheelModel = DEFAULT_WHEELS, duration: float = SEGMENT_S) -> list[Segment]:
    """The commands a wheel fit drives (about 20 s of driving), through the model the robot has now."""
    return _segments(FIT_MOTIONS, model, duration)


def held_out(model: WheelModel = DEFAULT_WHEELS, duration: float = SEGMENT_S) -> list[Segment]:
    """Other commands, never fitted on, to check a fit by its prediction of motion."""
    return _segments(HELD_OUT_MOTIONS, model, duration)


def measure_motion(t: np.ndarray, xy: np.ndarray, heading: np.ndarray) -> tuple[float, float] | None:
    """(v, psi) of a robot driving a constant command, from its poses; None with too few samples.

    psi is the slope of the unwrapped heading. v is the arc length per second: the chord between
    the mean of the first and of the last few poses, lengthened by (phi/2) / sin(phi/2) for the
    turn phi between them, signed by whether the robot moved along or against its heading.
    """
    t, xy, heading = np.asarray(t, float), np.asarray(xy, float).reshape(-1, 2), np.asarray(heading, float)
    if t.size < MIN_SAMPLES:
        return None
    unwrapped = np.unwrap(heading)
    dt = t - t.mean()
    psi = float(dt @ (unwrapped - unwrapped.mean()) / (dt @ dt))
    k = max(2, t.size // 6)
    span = float(t[-k:].mean() - t[:k].mean())
    chord = xy[-k:].mean(axis=0) - xy[:k].mean(axis=0)
    phi = psi * span
    arc = float(np.linalg.norm(chord)) * (1.0 if abs(phi) < 1e-6 else (phi / 2) / np.sin(phi / 2))
    mid = unwrapped[:k].mean() + phi / 2
    sign = 1.0 if chord @ np.array([np.cos(mid), np.sin(mid)]) >= 0 else -1.0
    return sign * arc / span, psi


def _solve(v: np.ndarray, psi: np.ndarray, m: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both equations divided by the nominal gains, so residuals are errors of v and of psi, alike in size."""
    zero = np.zeros_like(v)
    wm, wh = 1.0 / DEFAULT_WHEELS.a, 1.0 / DEFAULT_WHEELS.c
    rows = np.vstack([
        wm * np.column_stack([v, psi**2 * v, zero, zero, -h]),
        wh * np.column_stack([zero, zero, psi, -v * psi, -m]),
    ])
    target = np.concatenate([wm * m, wh * h])
    theta, *_ = np.linalg.lstsq(rows, target, rcond=None)
    residual = rows @ theta - target
    return theta, np.hypot(residual[: v.size], residual[v.size :])


def fit_wheels(
    v: np.ndarray, psi: np.ndarray, right: np.ndarray, left: np.ndarray, robot_id: int | None = None, note: str = ""
) -> WheelModel:
    """Least-squares (a, b, c, d, e) from measured motions and the bytes that caused them.

    Fitted twice: segments whose residual is far above the others' (a dropout, a stalled command
    stream, a bump) are left out of the second fit.
    """
    v, psi = np.ravel(v).astype(float), np.ravel(psi).astype(float)
    right, left = np.ravel(right).astype(float), np.ravel(left).astype(float)
    if v.size < 5:
        raise ValueError(f"a wheel fit needs at least five measured segments; got {v.size}")
    m, h = (right + left) / 2.0, (right - left) / 2.0
    _, residual = _solve(v, psi, m, h)
    keep = residual <= max(3.0 * float(np.median(residual)), 0.01)
    if keep.sum() < 5:
        keep[:] = True
    (a, b, c, d, e), _ = _solve(v[keep], psi[keep], m[keep], h[keep])
    if a <= 0 or c <= 0:
        raise ValueError(f"the fit gives no forward or turn gain (a={a:.2f}, c={c:.2f}): did the robot move?")
    return WheelModel(robot_id=robot_id, a=float(a), b=max(float(b), 0.0), c=float(c), d=max(float(d), 0.0),
                      imbalance=float(np.clip(e, -0.49, 0.49)), note=note)


def motion_error(model: WheelModel, right: np.ndarray, left: np.ndarray, v: np.ndarray, psi: np.ndarray) -> tuple[float, float]:
    """Median absolute error of the model's predicted (v, psi) for these bytes against the measured motion.

    The median, so that one segment spoilt by a dropout does not decide the comparison.
    """
    pv, ppsi = model.to_motion(np.asarray(right, float), np.asarray(left, float))
    return float(np.median(np.abs(pv - np.asarray(v)))), float(np.median(np.abs(ppsi - np.asarray(psi))))
