"""Reproduce the paper's Vanilla MPC and T-MPC baselines on the shared instance files.

    python3 benchmarks/reproduce_baselines.py [--episodes K] [--methods vanilla,tmpc] [--out FILE.md]

Runs every holonomic file (N = 3, 5, 7, 9; Random and Crossing) and maru-n7-continuous.npy
(diff-drive) with the authors' weights (the "published" configurations in
maru_fleet/navigation/weights.json, whatever a setting's default) and the published code's MPC
(its rollout runs on past the goal, ours stops there; its robots turn back at no cost), and
prints a Markdown table of ours beside the published numbers read from
../shared/benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from maru_fleet.navigation.presets import PUBLISHED  # noqa: E402
from sim.evaluate import evaluate  # noqa: E402
from sim.instances import load, published_table, shared_benchmarks  # noqa: E402

COLUMNS = {"vanilla": "Vanilla MPC", "tmpc": "T-MPC"}
# reference-notes: the published code's diff-drive simulation, first 20 continuous episodes
MARU_PUBLISHED_FIRST20 = {"vanilla": "80 / -", "tmpc": "90 / -"}


def cell(summary) -> str:
    return f"{100 * summary.success_rate:.0f} / {summary.mean_extra_time:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=None, help="first K episodes of each file")
    parser.add_argument("--methods", default="vanilla,tmpc")
    parser.add_argument("--sizes", default="3,5,7,9")
    parser.add_argument("--no-maru", action="store_true")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args()
    bench = shared_benchmarks(ROOT)
    if not bench.is_dir():
        sys.exit(f"shared benchmark files not found at {bench}")
    published = published_table(bench / "README.md")
    methods = args.methods.split(",")
    lines = [
        "| N | instances | method | ours: success % / extra s (all) | extra s (success only) | collision % | timeout % | published | wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    cells = [(n, kind) for n in map(int, args.sizes.split(",")) for kind in ("random", "crossing")]
    for n, kind in cells:
        inst = load(bench / f"holonomic-n{n}-{kind}.npy", robots=n)
        inst = inst.head(args.episodes) if args.episodes else inst
        for method in methods:
            t0 = time.perf_counter()
            report = evaluate(method, "holonomic", inst, weights_name=PUBLISHED, published_controller=True)
            wall = time.perf_counter() - t0
            s = report.summary
            pub = "{:.0f} / {:.2f}".format(*published[(n, kind)][method]) if (n, kind) in published else "?"
            succ = "-" if s.mean_extra_time_success is None else f"{s.mean_extra_time_success:.2f}"
            lines.append(
                f"| {n} | {kind.capitalize()} | {COLUMNS[method]} | {cell(s)} | {succ} | "
                f"{100 * s.collision_rate:.0f} | {100 * s.timeout_rate:.0f} | {pub} | {wall:.0f} |"
            )
            print(lines[-1], flush=True)
    if not args.no_maru:
        inst = load(bench / "maru-n7-continuous.npy", robots=7)
        inst = inst.head(args.episodes) if args.episodes else inst
        for method in methods:
            t0 = time.perf_counter()
            report = evaluate(method, "diff-drive", inst, weights_name=PUBLISHED, published_controller=True)
            wall = time.perf_counter() - t0
            s = report.summary
            first = report.episodes[:20]
            first_ok = 100 * sum(e.outcome == "success" for e in first) / len(first)
            succ = "-" if s.mean_extra_time_success is None else f"{s.mean_extra_time_success:.2f}"
            lines.append(
                f"| 7 | maru continuous ({s.episodes} ep; first 20: {first_ok:.0f}%) | {COLUMNS[method]} | "
                f"{cell(s)} | {succ} | {100 * s.collision_rate:.0f} | {100 * s.timeout_rate:.0f} | "
                f"first 20: {MARU_PUBLISHED_FIRST20[method]} | {wall:.0f} |"
            )
            print(lines[-1], flush=True)
    table = "\n".join(lines)
    print()
    print(table)
    if args.out:
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
