"""Score a submission on every section (env or mix) and report it: one table per section, the JSON report.

:func:`score_and_report` is what ``evaluate.py`` runs and what ``make_submission.py`` gets from it (through
``evaluate.py --json``); call it directly to score from Python.
"""

from __future__ import annotations

import sys
from contextlib import ExitStack
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .inputs import UserError, env_sources
from .loading import import_submission, submission_dir

COLUMNS = ["scenario", "seed", "score", "steps/total", "do-nothing", "sim/step", "screen/step", "fallbacks"]
COLUMNS += ["exceptions", "budget out", "guarded", "act p50 ms", "act p99 ms", "act max ms"]


def score_and_report(
    submissions: list[str | Path],
    env: str,
    seeds: list[int],
    stack: ExitStack,
    mix: str | None = None,
    max_step: int | None = None,
    k: int | None = None,
    logs: Path | None = None,
) -> list[dict]:
    """Score every section (env or mix), print one table each, and return the report that --json writes: one per
    submission, in order. Several submissions play the same episodes against one do-nothing baseline (what a
    paired comparison needs, for the price of one baseline).

    ``stack`` owns the temporary folders of extracted zips; ``logs`` keeps every episode (see ``scoring``; one
    submission only).
    """
    from .scoring import Submission, score_section  # grid2op is imported only once there is work to do

    if logs is not None and len(submissions) != 1:
        raise UserError(f"--logs is for one submission; {len(submissions)} were given")
    paths = [submission_dir(submission, stack) for submission in submissions]
    scored = [Submission(import_submission(path), path, k) for path in paths]
    sources = env_sources(env, mix)
    reports = [
        {
            "env": env,
            "mix": sources[0][0] if len(sources) == 1 else None,
            "submission": str(Path(submission).resolve()),
            "seeds": seeds,
            "max_step": max_step,
            "k": k,
            "logs": None if logs is None else str(logs.resolve()),
            "episodes": [],
        }
        for submission in submissions
    ]
    total = len(seeds) * len(sources) * len(submissions)
    with tqdm(total=total, desc="episodes", unit="ep", file=sys.stderr) as bar:
        for section, source in sources:
            sections = score_section(section, source, seeds, scored, max_step or -1, bar, logs)
            for report, episodes in zip(reports, sections, strict=True):
                report["episodes"] += episodes
                if len(sources) > 1:
                    report.setdefault("mixes", {})[section] = summarize(episodes)
                title = f"{env}{f' / mix {section}' if section else ''}"
                if len(submissions) > 1:
                    title += f" / {report['submission']}"
                tqdm.write(f"\n{table(title, episodes, summarize(episodes))}\n", file=sys.stdout)
    for report in reports:
        report["summary"] = summarize(report["episodes"])
    return reports


def summarize(episodes: list[dict]) -> dict:
    """Means over episodes (totals for fallbacks and exceptions); None where the agent does not count."""

    def mean(key: str) -> float | None:
        values = [e[key] for e in episodes]
        return None if None in values else float(np.mean(values))

    def total(key: str) -> int | None:
        values = [e[key] for e in episodes]
        return None if None in values else int(sum(values))

    return {
        "mean_score": mean("score"),
        "mean_steps": mean("steps"),
        "mean_total_steps": mean("total_steps"),
        "mean_simulate_per_step": mean("simulate_per_step"),
        "mean_screened_per_step": mean("screened_per_step"),
        "total_fallbacks": total("n_fallbacks"),
        "total_exceptions": total("n_exceptions"),
        "total_budget_spent_steps": total("budget_spent_steps"),
        "total_guard_steps": total("guard_steps"),
        "mean_act_p50_ms": mean("act_p50_ms"),
        "mean_act_p99_ms": mean("act_p99_ms"),
        "max_act_ms": max(e["act_max_ms"] for e in episodes),
        "mean_do_nothing_steps": mean("do_nothing_steps"),
        "do_nothing": {
            "mean_score": 0.0,  # the score is rescaled so that do-nothing scores 0
            "mean_steps": mean("do_nothing_steps"),
            "simulate_per_step": 0.0,
            "act_p50_ms": mean("do_nothing_act_ms"),
        },
    }


def table(title: str, episodes: list[dict], summary: dict) -> str:
    """The per-episode table with a mean row; '-' where the agent does not count a column."""
    rows = [
        [e["scenario"], str(e["seed"]), f"{e['score']:.2f}", f"{e['steps']}/{e['total_steps']}"]
        + [str(e["do_nothing_steps"]), f"{e['simulate_per_step']:.2f}", fmt(e["screened_per_step"], ".1f")]
        + [fmt(e["n_fallbacks"], "d"), fmt(e["n_exceptions"], "d"), fmt(e["budget_spent_steps"], "d")]
        + [fmt(e["guard_steps"], "d")]
        + [f"{e['act_p50_ms']:.2f}", f"{e['act_p99_ms']:.2f}", f"{e['act_max_ms']:.1f}"]
        for e in episodes
    ]
    s = summary
    rows.append(
        ["mean", "", f"{s['mean_score']:.2f}", f"{s['mean_steps']:.1f}/{s['mean_total_steps']:.1f}"]
        + [f"{s['mean_do_nothing_steps']:.1f}", f"{s['mean_simulate_per_step']:.2f}"]
        + [fmt(s["mean_screened_per_step"], ".1f"), fmt(s["total_fallbacks"], "d", " total")]
        + [fmt(s["total_exceptions"], "d", " total"), fmt(s["total_budget_spent_steps"], "d", " total")]
        + [fmt(s["total_guard_steps"], "d", " total")]
        + [f"{s['mean_act_p50_ms']:.2f}", f"{s['mean_act_p99_ms']:.2f}"]
        + [f"{s['max_act_ms']:.1f} max"]
    )
    widths = [max(len(r[c]) for r in [COLUMNS, *rows]) for c in range(len(COLUMNS))]
    line = lambda r: "  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True))  # noqa: E731
    rule = "-" * len(line(COLUMNS))
    dn = s["do_nothing"]
    foot = f"do-nothing: score 0 by definition, 0 simulate calls per step, act p50 {dn['act_p50_ms']:.4f} ms"
    return "\n".join([title, rule, line(COLUMNS), rule, *map(line, rows[:-1]), rule, line(rows[-1]), rule, foot])


def fmt(value: float | int | None, spec: str, suffix: str = "") -> str:
    return "-" if value is None else f"{value:{spec}}{suffix}"
