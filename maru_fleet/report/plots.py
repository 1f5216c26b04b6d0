"""PNG figures in the manner of the paper: success and timeout bars, extra-time bars, paths."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from maru_fleet.messages import FleetSnapshot, Goal  # noqa: E402
from maru_fleet.report.stats import Drop, GroupSummary  # noqa: E402

_COLOURS = plt.get_cmap("tab10").colors


def _methods(summaries: Sequence[GroupSummary]) -> list[str]:
    return sorted({s.method for s in summaries})


def _settings_by_kind(summaries: Sequence[GroupSummary]) -> dict[str, list[int]]:
    kinds: dict[str, set[int]] = {}
    for s in summaries:
        kinds.setdefault(s.kind, set()).add(s.robots)
    return {kind: sorted(robots) for kind, robots in sorted(kinds.items())}


def _grouped_bars(
    summaries: Sequence[GroupSummary], out: Path, title: str, ylabel: str, draw: str
) -> Path:
    methods = _methods(summaries)
    kinds = _settings_by_kind(summaries)
    lookup = {(s.kind, s.robots, s.method): s for s in summaries}
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.5 * len(kinds), 3.6), squeeze=False, sharey=True)
    width = 0.8 / max(1, len(methods))
    for ax, (kind, robot_counts) in zip(axes[0], kinds.items()):
        x = np.arange(len(robot_counts))
        for m, method in enumerate(methods):
            colour = _COLOURS[m % len(_COLOURS)]
            rows = [lookup.get((kind, n, method)) for n in robot_counts]
            pos = x - 0.4 + width * (m + 0.5)
            if draw == "success":
                success = np.array([100 * r.success.value if r else np.nan for r in rows])
                timeout = np.array([100 * r.timeout.value if r else np.nan for r in rows])
                low = np.array([100 * (r.success.value - r.success.interval[0]) if r else 0 for r in rows])
                high = np.array([100 * (r.success.interval[1] - r.success.value) if r else 0 for r in rows])
                low, high = np.clip(low, 0, None), np.clip(high, 0, None)  # rounding at 0 % and 100 %
                ax.bar(pos, success, width, color=colour, label=method, yerr=[low, high], capsize=2)
                ax.bar(pos, timeout, width, bottom=success, color="white", edgecolor=colour, hatch="///")
            else:
                extra = [r.mean_extra_time if r else np.nan for r in rows]
                ax.bar(pos, extra, width, color=colour, label=method)
        ax.set_xticks(x, [f"N={n}" for n in robot_counts])
        ax.set_title(kind.capitalize())
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    if draw == "success":
        axes[0][0].set_ylim(0, 105)
    axes[0][-1].legend(fontsize=8, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_success(summaries: Sequence[GroupSummary], out: str | os.PathLike[str]) -> Path:
    """Success rate (solid, with 95 % Wilson interval) and timeout rate (hatched, stacked on it)."""
    return _grouped_bars(summaries, Path(out), "Success (solid) and timeout (hatched)", "% of episodes", "success")


def plot_extra_time(summaries: Sequence[GroupSummary], out: str | os.PathLike[str]) -> Path:
    """Mean extra time to goal over every robot of every episode (the published figure)."""
    return _grouped_bars(summaries, Path(out), "Mean extra time to goal", "seconds", "extra")


def plot_drop(drops: Sequence[Drop], out: str | os.PathLike[str], examined: str, reference: str) -> Path:
    """Success of each method in both sets of runs, side by side per setting."""
    labels = [f"{d.method}\nN={d.robots} {d.kind}" for d in drops]
    x = np.arange(len(drops))
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(drops) + 1), 3.6))
    ax.bar(x - 0.2, [100 * d.success_reference for d in drops], 0.4, label=reference, color=_COLOURS[0])
    ax.bar(x + 0.2, [100 * d.success_examined for d in drops], 0.4, label=examined, color=_COLOURS[1])
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("success, % of shared instances")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def plot_trajectories(
    snapshots: Sequence[FleetSnapshot], goals: Sequence[Goal], out: str | os.PathLike[str], title: str, discs: int = 4
) -> Path:
    """Paths coloured per robot, start (circle) and goal (star) markers, discs at a few times."""
    fig, ax = plt.subplots(figsize=(6, 6))
    ids = sorted({r.robot_id for s in snapshots for r in s.robots})
    for robot_id in ids:
        colour = _COLOURS[(robot_id - 1) % len(_COLOURS)]
        states = [r for s in snapshots for r in s.robots if r.robot_id == robot_id]
        xy = np.array([(r.x, r.y) for r in states])
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.5, label=f"robot {robot_id}")
        ax.plot(*xy[0], "o", color=colour, ms=6)
        for k in np.linspace(0, len(states) - 1, discs).astype(int):
            ax.add_patch(Circle((states[k].x, states[k].y), states[k].radius, color=colour, alpha=0.2))
    for goal in goals:
        ax.plot(goal.x, goal.y, "*", ms=12, color=_COLOURS[(goal.robot_id - 1) % len(_COLOURS)], mec="black")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (units)")
    ax.set_ylabel("y (units)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)
