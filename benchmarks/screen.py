"""The batched power-flow screen (submission/screen.py) against obs.simulate on recorded critical states (issue 8).

Plays episodes (do-nothing, or the shipped agent) on track 1 and both track-2 mixes with evaluation seeds, and at
each critical state (max rho >= --rho, or do-nothing simulated to end the game) takes the table actions the agent
would consider (``submission.rules.table_candidates``: substations in cooldown and no-ops dropped), screens them in
one batch and simulates every one of them, in the same run. Prints, per source and overall:

- cost per candidate: the screen (ms per row, the state's setup included, and the setup alone) and simulate, and
  their ratio;
- |delta max rho| between the screen and simulate over the rows both model (p50, p99, max), and the share of rows
  the screen leaves to simulate (unsupported);
- decisions: the share of states where "screen, then simulate the best M screened rows and every unsupported one,
  play the lowest simulated risk if it beats do-nothing" plays what "simulate every candidate" plays (the same
  action, or one with the same simulated risk), for each M, and the simulate calls per state that takes.

    python benchmarks/screen.py --states 20
    python benchmarks/screen.py --json screen.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from submission.actions import ActionTable  # noqa: E402
from submission.risk import max_rho  # noqa: E402
from submission.rules import table_candidates  # noqa: E402
from submission.screen import Screen  # noqa: E402
from training.scenarios import make_env, mixes  # noqa: E402

SOURCES = {
    "track1": ("l2rpn_neurips_2020_track1", None, 0.6),
    "x1": ("l2rpn_neurips_2020_track2", "x1", 0.2),
    "x2.5": ("l2rpn_neurips_2020_track2", "x2.5", 0.2),
}  # name: (env, mix, share of --states); fmt: skip
CONFIRM = (1, 2, 3, 5)


def seeds(text: str) -> list[int]:
    """``0-19`` or ``0,3,7``: evaluation seeds 0-99 only (100-9999 are reserved, >= 10000 are training's)."""
    values: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        values += range(int(low), int(high or low) + 1)
    if not values or any(not 0 <= s <= 99 for s in values):
        raise argparse.ArgumentTypeError(f"{text!r}: this benchmark only plays evaluation seeds 0-99")
    return values


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--states", type=int, default=200, help="critical states in all (default: %(default)s), shared "
                   "60%% track 1, 20%% each track-2 mix (a track-2 state simulates 2x more candidates)")  # fmt: skip
    p.add_argument("--sources", nargs="+", default=list(SOURCES), choices=list(SOURCES), help="grids (default: all)")
    p.add_argument("--seeds", type=seeds, default=seeds("0-99"), help="episode seeds, within 0-99 (default: 0-99)")
    p.add_argument("--policy", choices=("do-nothing", "agent"), default="do-nothing",
                   help="who plays the episodes: do-nothing, or the shipped agent (default: %(default)s)")  # fmt: skip
    p.add_argument("--rho", type=float, default=0.95, help="critical when max rho >= this (default: %(default)s)")
    p.add_argument("--per-episode", type=int, default=8, help="at most this many states per episode (default: 8)")
    p.add_argument("--stride", type=int, default=4, help="at least this many steps between two (default: 4)")
    p.add_argument("--json", type=Path, default=None, help="write the summary and every state's record here")
    return p.parse_args(argv)


def simulated(obs: Any, action: Any) -> float | None:
    """The search's judgement of one candidate: None when dropped (raises, illegal, ambiguous, game over, NaN)."""
    try:
        sim_obs, _, done, info = obs.simulate(action)
    except Exception:
        return None
    if done or info.get("is_illegal") or info.get("is_ambiguous") or info.get("exception"):
        return None
    value = max_rho(sim_obs.rho)
    return value if math.isfinite(value) else None


def decide(labels: list[str], sim: np.ndarray, rows: np.ndarray, baseline: float | None) -> tuple[str, float]:
    """What the search plays among ``rows`` (indices): the lowest simulated risk if it beats do-nothing."""
    valid = [i for i in rows if not np.isnan(sim[i])]
    if not valid:
        return "do-nothing", math.inf if baseline is None else baseline
    best = min(valid, key=lambda i: sim[i])
    if baseline is not None and sim[best] >= baseline:
        return "do-nothing", baseline
    return labels[best], float(sim[best])


def measure(obs: Any, table: ActionTable, screen: Screen, space: Any) -> dict:
    """Screen then simulate every candidate of one state; the record the summary is made of."""
    cands = list(table_candidates(obs, table, np.arange(len(table)), space))
    labels, actions = [c[0] for c in cands], [c[1] for c in cands]
    index = [int(lb.split(":")[1]) if a is table[int(lb.split(":")[1])] else None for lb, a in cands]
    t0 = time.perf_counter()
    screen.score(obs, [space()])
    t1 = time.perf_counter()
    result = screen.score(obs, actions, index)
    t2 = time.perf_counter()
    sim = np.array([np.nan if (r := simulated(obs, a)) is None else r for a in actions])
    t3 = time.perf_counter()
    baseline = simulated(obs, space())
    both = result.supported & np.isfinite(result.risk) & ~np.isnan(sim)
    full = decide(labels, sim, np.arange(len(cands)), baseline)
    ranked = np.flatnonzero(result.supported & np.isfinite(result.risk))
    ranked, unsupported = ranked[np.argsort(result.risk[ranked], kind="stable")], np.flatnonzero(~result.supported)
    confirm = {}
    for m in CONFIRM:
        picked = decide(labels, sim, np.concatenate([ranked[:m], unsupported]), baseline)
        same = picked[0] == full[0] or abs(picked[1] - full[1]) <= 1e-7
        confirm[m] = {"same": bool(same), "simulate": int(min(m, ranked.size) + unsupported.size)}
    return {
        "n": len(cands), "rows": int(result.n_rows), "setup_s": t1 - t0, "screen_s": t2 - t1, "simulate_s": t3 - t2,
        "delta": np.abs(result.risk[both] - sim[both]).tolist(), "unsupported": int(unsupported.size),
        "screen_game_over_sim_valid": int(np.sum(result.supported & np.isinf(result.risk) & ~np.isnan(sim))),
        "decision": full[0], "confirm": confirm,
    }  # fmt: skip


def episodes(env: Any, args: argparse.Namespace, agent: Any):
    """Yields ``(seed, obs)`` at the critical states of the episodes of ``args.seeds`` (``per_episode`` at most)."""
    n_series, do_nothing = len(env.chronics_handler.available_chronics()), env.action_space()
    for seed in args.seeds:
        obs = env.reset(seed=seed, options={"time serie id": seed % n_series})
        reward, done, kept, last = 0.0, False, 0, -args.stride
        while not done and kept < args.per_episode:
            # step 0 is skipped: on track 2 obs.simulate diverges there whatever the action
            lost = obs.current_step > 0 and obs.rho.max() < args.rho and simulated(obs, do_nothing) is None
            if (obs.rho.max() >= args.rho and obs.current_step > 0 or lost) and obs.current_step - last >= args.stride:
                kept, last = kept + 1, obs.current_step
                yield seed, obs
            action = do_nothing if agent is None else agent.act(obs, reward, done)
            obs, reward, done, _ = env.step(action)


def run_source(name: str, args: argparse.Namespace, quota: int) -> list[dict]:
    env_name, mix, _ = SOURCES[name]
    root = make_env(env_name)
    env = mixes(root)[mix]
    table = ActionTable(ROOT / "submission" / "models" / env_name / "actions.json", env.action_space)
    t = time.perf_counter()
    screen = Screen.build(env.action_space, table.actions, env.parameters)
    build_s = time.perf_counter() - t
    agent = None
    if args.policy == "agent":
        from submission.loader import find_model, load_agent

        agent = load_agent(
            env.action_space, find_model(env.action_space, ROOT / "submission"), parameters=env.parameters
        )
    records = []
    for seed, obs in episodes(env, args, agent):
        records.append({"source": name, "seed": seed, "step": int(obs.current_step), "build_s": build_s,
                        **measure(obs, table, screen, env.action_space)})  # fmt: skip
        print(f"\r{name}: {len(records)}/{quota} states", end="", file=sys.stderr, flush=True)
        if len(records) >= quota:
            break
    print(file=sys.stderr)
    return records


def summary(records: list[dict]) -> dict:
    """The figures of the module docstring over ``records``."""
    n = sum(r["n"] for r in records)
    delta = np.concatenate([r["delta"] for r in records]) if records else np.zeros(0)
    screen_s, setup_s = sum(r["screen_s"] for r in records), sum(r["setup_s"] for r in records)
    sim_ms = 1e3 * sum(r["simulate_s"] for r in records) / max(n, 1)
    out = {
        "states": len(records), "candidates_per_state": n / max(len(records), 1),
        "screen_ms_per_row": 1e3 * screen_s / max(n, 1), "setup_ms_per_state": 1e3 * setup_s / max(len(records), 1),
        "simulate_ms_per_row": sim_ms, "ratio": sim_ms / max(1e3 * screen_s / max(n, 1), 1e-12),
        "swept_rows_per_candidate": sum(r["rows"] for r in records) / max(n, 1),
        "delta_p50": float(np.quantile(delta, 0.5)) if delta.size else None,
        "delta_p99": float(np.quantile(delta, 0.99)) if delta.size else None,
        "delta_max": float(delta.max()) if delta.size else None,
        "unsupported_share": sum(r["unsupported"] for r in records) / max(n, 1),
        "screen_game_over_but_simulate_valid": sum(r["screen_game_over_sim_valid"] for r in records),
        "acting_states": sum(r["decision"] != "do-nothing" for r in records),
    }  # fmt: skip
    for m in CONFIRM:
        out[f"same_decision_M{m}"] = sum(r["confirm"][m]["same"] for r in records) / max(len(records), 1)
        out[f"simulate_per_state_M{m}"] = sum(r["confirm"][m]["simulate"] for r in records) / max(len(records), 1)
    return out


def print_table(summaries: dict[str, dict]) -> None:
    keys = list(next(iter(summaries.values())))
    print(f"{'':38}" + "".join(f"{k:>12}" for k in summaries))
    for key in keys:
        cells = [summaries[s][key] for s in summaries]
        print(f"{key:38}" + "".join(f"{'-':>12}" if c is None else f"{c:>12.4g}" for c in cells))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    share = sum(SOURCES[s][2] for s in args.sources)
    records: list[dict] = []
    for name in args.sources:
        records += run_source(name, args, max(1, round(args.states * SOURCES[name][2] / share)))
    summaries = {s: summary([r for r in records if r["source"] == s]) for s in args.sources}
    summaries["all"] = summary(records)
    print_table(summaries)
    if args.json is not None:
        states = [{**r, "delta": max(r["delta"], default=None)} for r in records]  # the largest per state
        doc = {"args": {**vars(args), "json": str(args.json)}, "summary": summaries, "states": states}
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
