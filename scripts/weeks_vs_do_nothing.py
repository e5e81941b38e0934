"""The shipped agent against do-nothing, week by week, from scripts/evaluate_weeks.sh's JSON files (issue 24).

    .venv/bin/python scripts/weeks_vs_do_nothing.py runs/weeks_eval/l2rpn_neurips_2020_track1/*.json

prints a markdown table (week, seed, score, agent steps, do-nothing steps) and a summary line: weeks scored, the
mean score, the weeks where the agent lasted fewer steps than do-nothing, and those where it scored below 0
(do-nothing's score: a week both play to the end scores the operational cost against do-nothing's, so it can be
just below 0).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(paths: list[str]) -> int:
    episodes = sorted(
        (e for p in paths for e in json.loads(Path(p).read_text())["episodes"]), key=lambda e: e["scenario"]
    )
    if not episodes:
        print("no episodes", file=sys.stderr)
        return 1
    print("| week | seed | score | agent steps | do-nothing steps |\n|---|---|---|---|---|")
    for e in episodes:
        print(f"| {e['scenario']} | {e['seed']} | {e['score']:.3f} | {e['steps']}/{e['total_steps']} | "
              f"{e['do_nothing_steps']} |")  # fmt: skip
    shorter = [e["scenario"] for e in episodes if e["steps"] < e["do_nothing_steps"]]
    below = [f"{e['scenario']} ({e['score']:.3f})" for e in episodes if e["score"] < 0]
    whole = sum(e["steps"] == e["total_steps"] for e in episodes)
    mean = sum(e["score"] for e in episodes) / len(episodes)
    print(f"\n{len(episodes)} weeks: mean score {mean:.2f}; {whole} played to the end; fewer steps than do-nothing: "
          f"{len(shorter)} {shorter}; score below 0: {len(below)} {below}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
