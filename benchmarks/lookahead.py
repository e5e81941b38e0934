"""What the look-ahead costs at the states where it works, and what it decides there (issue 23).

    python benchmarks/lookahead.py                      # track 1, evaluation seeds 0-4, both scenarios
    python benchmarks/lookahead.py --seeds 0 --json out.json

From each (seed, scenario), do-nothing is played to the first step whose max rho reaches each band (0.9: a quiet
step the look-ahead weighs against attacks; 0.95: a step that needs action, where do no harm judges the chosen
action); there the shipped agent acts once with the look-ahead off and once with it on (``lookahead_horizon``,
default 12). Printed per state: screened rows, simulate calls and act() ms of each, what the look-ahead decided
(``prepared``: a topology played on the quiet step; ``kept``: do-nothing kept back by do no harm) and the labels.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation.inputs import parse_seeds  # noqa: E402
from submission.loader import find_model, load_agent  # noqa: E402
from submission.lookahead import Threat  # noqa: E402
from training.scenarios import make_env  # noqa: E402

BANDS = (0.9, 0.95)


def states(e, seed: int, scenario: int, bands: tuple[float, ...]):
    """(band, step, observation) at the first step do-nothing reaches each band's max rho."""
    e.set_id(scenario)
    obs, step, todo = e.reset(seed=seed), 0, list(bands)
    while todo:
        while todo and obs.rho.max() >= todo[0]:
            yield todo.pop(0), step, obs
        obs, _, done, _ = e.step(e.action_space({}))
        step += 1
        if done:
            return


def act_once(agent, obs) -> dict:
    agent.reset(obs)
    start = time.perf_counter()
    agent.act(obs, 0.0, False)
    record = agent.step_records[-1]
    return {"label": record["label"], "rows": record["n_screened"], "simulate": record["n_simulate"],
            "ms": (time.perf_counter() - start) * 1000.0, "lookahead": record["lookahead"]}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="l2rpn_neurips_2020_track1", help="bundled env name or dataset folder")
    p.add_argument("--seeds", nargs="+", default=["0-4"], help="evaluation seeds (0-99), integers or ranges")
    p.add_argument("--horizon", type=int, default=12, help="lookahead_horizon of the agent with the look-ahead on")
    p.add_argument("--json", type=Path, help="also write the rows as JSON")
    ns = p.parse_args(argv)
    e = make_env(ns.env)
    model, threat = find_model(e.action_space, ROOT / "submission"), Threat.from_env(e)
    agents = {
        name: load_agent(e.action_space, model, {"lookahead_horizon": h}, parameters=e.parameters, threat=threat)
        for name, h in (("off", None), ("on", ns.horizon))
    }
    rows = []
    for seed in tqdm(parse_seeds(ns.seeds), desc="seeds"):
        for scenario in (0, 1):
            for band, step, obs in states(e, seed, scenario, BANDS):
                found = {name: act_once(agent, obs) for name, agent in agents.items()}
                rows.append({"seed": seed, "scenario": scenario, "band": band, "step": step, **found})
    head = f"{'seed':>4} {'scen':>4} {'band':>5} {'step':>4} | {'rows off':>8} {'rows on':>7} {'sim off':>7} "
    head += f"{'sim on':>6} {'ms off':>7} {'ms on':>7} | decided  labels (off / on)"
    print(head)
    for r in rows:
        off, on = r["off"], r["on"]
        print(f"{r['seed']:>4} {r['scenario']:>4} {r['band']:>5} {r['step']:>4} | {off['rows']:>8} {on['rows']:>7} "
              f"{off['simulate']:>7} {on['simulate']:>6} {off['ms']:>7.1f} {on['ms']:>7.1f} | "
              f"{on['lookahead'] or '-':8} {off['label']} / {on['label']}")  # fmt: skip
    for band in BANDS:
        part = [r for r in rows if r["band"] == band]
        if part:
            ms, n_rows = np.array([r["on"]["ms"] for r in part]), np.mean([r["on"]["rows"] for r in part])
            decided = {k: sum(r["on"]["lookahead"] == k for r in part) for k in ("prepared", "kept")}
            print(
                f"band {band}: {len(part)} states; look-ahead on: rows mean {n_rows:.0f}, act ms p50 "
                f"{np.median(ms):.1f} max {ms.max():.1f}; prepared {decided['prepared']}, kept {decided['kept']}"
            )
    if ns.json:
        ns.json.write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
