"""The report as Markdown: what was read, rates with intervals, paired tests, drops, figures."""

from __future__ import annotations

from collections.abc import Sequence

from maru_fleet.report.episodes import Episode
from maru_fleet.report.stats import CONFIDENCE, Drop, GroupSummary, PairedComparison, Rate


def _pct(rate: Rate) -> str:
    low, high = rate.interval
    return f"{100 * rate.value:.1f} [{100 * low:.0f}, {100 * high:.0f}]"


def _seconds(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def _p(value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value:.2g}" + (" *" if value < 0.05 else "")


def summary_table(summaries: Sequence[GroupSummary]) -> list[str]:
    ci = f"{100 * CONFIDENCE:.0f} % Wilson interval"
    lines = [
        f"| N | kind | method | episodes | success % [{ci}] | collision % | timeout % | other | "
        "extra time, all (s) | extra time, successes (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        other = ", ".join(f"{k} {v}" for k, v in s.other.items()) or "–"
        lines.append(
            f"| {s.robots} | {s.kind} | {s.method} | {s.episodes} | {_pct(s.success)} | {_pct(s.collision)} | "
            f"{_pct(s.timeout)} | {other} | {s.mean_extra_time:.2f} | {_seconds(s.mean_extra_time_success)} |"
        )
    return lines


def comparison_table(comparisons: Sequence[PairedComparison]) -> list[str]:
    lines = [
        "| N | kind | a | b | paired | both ok | only a | only b | neither | McNemar p | "
        "both ok: extra a (s) | extra b (s) | Wilcoxon p |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in comparisons:
        lines.append(
            f"| {c.robots} | {c.kind} | {c.a} | {c.b} | {c.pairs} | {c.both} | {c.only_a} | {c.only_b} | "
            f"{c.neither} | {_p(c.mcnemar_p)} | {_seconds(c.mean_extra_a)} | {_seconds(c.mean_extra_b)} | "
            f"{_p(c.wilcoxon_p)} |"
        )
    return lines


def drop_table(drops: Sequence[Drop], examined: str, reference: str) -> list[str]:
    lines = [
        f"| N | kind | method | shared instances | success {reference} % | success {examined} % | "
        "drop (points) | McNemar p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for d in drops:
        lines.append(
            f"| {d.robots} | {d.kind} | {d.method} | {d.pairs} | {100 * d.success_reference:.1f} | "
            f"{100 * d.success_examined:.1f} | {d.points:+.1f} | {_p(d.mcnemar_p)} |"
        )
    return lines


def mixed_instance_sets(episodes: Sequence[Episode]) -> list[str]:
    """Settings whose files name different instance sets: pairing them by index is meaningless."""
    named: dict[tuple[int, str], set[str]] = {}
    for episode in episodes:
        if episode.instances:
            named.setdefault(episode.setting, set()).add(episode.instances)
    return [
        f"- N={robots} {kind}: the files name different instance sets ({'; '.join(sorted(sets))}), "
        "so the paired tests below compare different instances"
        for (robots, kind), sets in sorted(named.items())
        if len(sets) > 1
    ]


def render(
    *,
    episodes: Sequence[Episode],
    sources: Sequence[tuple[str, int]],
    reference_sources: Sequence[tuple[str, int]],
    summaries: Sequence[GroupSummary],
    reference_summaries: Sequence[GroupSummary],
    comparisons: Sequence[PairedComparison],
    drops: Sequence[Drop],
    figures: Sequence[tuple[str, str]],
) -> str:
    out = ["# maru-fleet report", "", "## Results read", ""]
    out += [f"- `{path}`: {count} episodes" for path, count in sources]
    if reference_sources:
        out += ["", "Compared against (`--vs`):", ""]
        out += [f"- `{path}`: {count} episodes" for path, count in reference_sources]
    out += [
        "",
        "## Outcomes",
        "",
        "Extra time, all: the mean over every robot of every episode, a robot that collided or never "
        "arrived counted at the time limit (the published figure). Extra time, successes: the same "
        "over successful episodes only.",
        "",
        *summary_table(summaries),
    ]
    if reference_summaries:
        out += ["", "### Outcomes of the `--vs` runs", "", *summary_table(reference_summaries)]
    out += ["", "## Methods compared, paired by instance", ""]
    warnings = mixed_instance_sets(episodes)
    if warnings:
        out += ["**Warning:**", "", *warnings, ""]
    if comparisons:
        out += [
            "McNemar's exact test on success over the instances both methods ran; Wilcoxon's "
            "signed-rank test on extra time over the instances where both succeeded. * p < 0.05.",
            "",
            *comparison_table(comparisons),
        ]
    else:
        out += ["Only one method per setting: nothing to compare."]
    if reference_sources:
        out += ["", "## Drop in success against the `--vs` runs", ""]
        if drops:
            out += [
                "Drop = success in the `--vs` runs minus success in the results, on the instances both "
                "ran (positive: the results did worse, as in a simulation-to-real drop). McNemar's "
                "exact test pairs each instance's two runs.",
                "",
                *drop_table(drops, "results", "--vs"),
            ]
        else:
            out += ["No method ran the same instances in both sets: no drop to report."]
    if figures:
        out += ["", "## Figures", ""]
        out += [f"![{caption}]({name})" for name, caption in figures]
    return "\n".join(out) + "\n"
