"""Trajectory figures of one episode, in the style of the paper's figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_episode(
    traj: np.ndarray,
    goals: np.ndarray,
    radius: float,
    out: str | Path,
    title: str,
    end_step: int | None = None,
    dt: float = 0.1,
    snapshots: int = 4,
) -> Path:
    """Draw one episode's trajectories (T+1, N, 2) to a PNG.

    Each agent has its own colour: its path, a hollow start marker, a star at its goal, and its
    disc (true radius) at a few evenly spaced times, fading from early to late.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    last = traj.shape[0] - 1 if end_step is None or end_step < 0 else min(end_step, traj.shape[0] - 1)
    path = traj[: last + 1]
    n = traj.shape[1]
    colours = plt.get_cmap("tab10" if n <= 10 else "tab20")(np.arange(n) % (10 if n <= 10 else 20))
    times = np.unique(np.linspace(0, last, snapshots + 1).round().astype(int))

    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=120)
    for i in range(n):
        c = colours[i]
        ax.plot(path[:, i, 0], path[:, i, 1], color=c, lw=1.4)
        ax.plot(*path[0, i], marker="o", ms=9, mfc="none", mec=c, mew=1.5)
        ax.plot(*goals[i], marker="*", ms=11, color=c, mec="black", mew=0.4)
        for k, t in enumerate(times):
            alpha = 0.15 + 0.6 * k / max(len(times) - 1, 1)
            ax.add_patch(Circle(tuple(path[t, i]), radius, color=c, alpha=alpha, lw=0))
    for k, t in enumerate(times):
        ax.annotate(f"t={t * dt:.1f}", xy=(0.02, 0.97 - 0.04 * k), xycoords="axes fraction", fontsize=7)
    pts = np.concatenate([path.reshape(-1, 2), goals])
    lo, hi = pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.25)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
