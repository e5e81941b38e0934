"""Paired comparison of two configurations on the same episodes (STYLE 15): per-episode score differences, their
mean and standard error, and the verdict (a difference under two standard errors is a tie).

    python -m evaluation.paired --a runs/a/*.json --b runs/b/*.json     # evaluate.py --json reports, any chunks

Episodes are matched by (mix, scenario, seed); only those both sides played count. Week folders have no mix: two
weeks of the same name and seed from two folders (the two track-2 mixes) are refused, compare them one folder at a
time.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def _outcome(episode: dict) -> tuple:
    return episode["score"], episode.get("steps"), episode.get("do_nothing_steps")


def episodes(paths: list[Path]) -> dict[tuple, dict]:
    """(mix, scenario, seed) -> the episode, from ``evaluate.py --json`` reports (each episode names its mix).

    Raises ValueError when two reports hold the same key with a different outcome (score, steps, do-nothing's
    steps): two episodes would be paired as one (week folders of both track-2 mixes name their weeks alike and have
    no mix)."""
    found: dict[tuple, dict] = {}
    where: dict[tuple, Path] = {}
    for path in paths:
        for e in json.loads(Path(path).read_text(encoding="utf-8"))["episodes"]:
            key = (e.get("mix"), e["scenario"], int(e["seed"]))
            if key in found and _outcome(found[key]) != _outcome(e):
                raise ValueError(
                    f"{path} and {where[key]} both hold episode {key} with different outcomes (two env folders "
                    "with the same week names, such as both track-2 mixes?): compare one folder at a time"
                )
            found[key], where[key] = e, Path(path)
    return found


def compare(a: dict[tuple, dict], b: dict[tuple, dict]) -> dict:
    """Mean scores, the paired difference b - a and its standard error, and the shorter-than-do-nothing counts."""
    keys = sorted(set(a) & set(b), key=lambda k: (str(k[0]), k[2]))
    if not keys:
        raise ValueError("no episode is in both sets")
    diff = np.array([b[k]["score"] - a[k]["score"] for k in keys])
    se = float(diff.std(ddof=1) / math.sqrt(diff.size)) if diff.size > 1 else math.inf
    shorter = {side: sum(e[k]["steps"] < e[k]["do_nothing_steps"] for k in keys) for side, e in (("a", a), ("b", b))}
    verdict = "tie" if abs(diff.mean()) <= 2 * se else ("b better" if diff.mean() > 0 else "a better")
    return {
        "episodes": len(keys),
        "mean_a": float(np.mean([a[k]["score"] for k in keys])),
        "mean_b": float(np.mean([b[k]["score"] for k in keys])),
        "mean_difference": float(diff.mean()),
        "standard_error": se,
        "verdict": verdict,
        "shorter_than_do_nothing": shorter,
        "moved": [  # (scenario, seed, a's score, b's): a week folder's scenario is the week
            (k[1], k[2], round(a[k]["score"], 2), round(b[k]["score"], 2))
            for k, d in zip(keys, diff, strict=True)
            if abs(d) > 0.1
        ],  # fmt: skip
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--a", nargs="+", type=Path, required=True, help="evaluate.py --json reports of configuration a")
    p.add_argument("--b", nargs="+", type=Path, required=True, help="evaluate.py --json reports of configuration b")
    p.add_argument("--json", type=Path, help="also write the comparison to this file")
    ns = p.parse_args(argv)
    try:
        result = compare(episodes(ns.a), episodes(ns.b))
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    shorter = result["shorter_than_do_nothing"]
    print(
        f"{result['episodes']} paired episodes: a {result['mean_a']:.2f}, b {result['mean_b']:.2f}; "
        f"b - a = {result['mean_difference']:+.2f} ± {result['standard_error']:.2f} (SE): {result['verdict']}; "
        f"shorter than do-nothing: a {shorter['a']}, b {shorter['b']}"
    )
    for scenario, seed, score_a, score_b in result["moved"]:
        print(f"  {scenario} seed {seed}: {score_a} -> {score_b}")
    if ns.json:
        ns.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
