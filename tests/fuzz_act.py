"""Fuzzing ``SASAgent.act()`` with degenerate observations: it must never raise, and only return legal actions.

Each case takes a real observation (do-nothing played to a random step of an evaluation seed, 0-99), breaks it
in a few random ways (non-finite loadings, ``simulate`` raising or lacking forecasts or ending the game, every
substation and line in cooldown, lines shown disconnected, random topologies, the policy itself raising), and
calls ``act()`` with a shipped or an eager agent configuration. Checks per case:

- no exception leaves ``act()``;
- the returned action is a grid2op action, not ambiguous, and legal by the environment's own rules (simulated
  from the untouched observation, ``info["is_illegal"]``);
- the agent counted what went wrong: a raising ``simulate`` in ``n_exceptions``, a raising policy in
  ``n_fallbacks``.

    python tests/fuzz_act.py --cases 1000          # prints the figures docs/failing_loudly.md quotes
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from grid2op.Action import BaseAction  # noqa: E402
from grid2op.Exceptions import NoForecastAvailable  # noqa: E402
from helpers import MODELS, env  # noqa: E402

from submission.loader import load_agent  # noqa: E402
from submission.threat import Opponent  # noqa: E402

CASE14, TRACK1 = "l2rpn_case14_sandbox", "l2rpn_neurips_2020_track1"
CONFIGS = {
    "shipped": {},
    "eager": {"rho_threshold": 0.0},
    "eager+redispatch": {"rho_threshold": 0.0, "redispatch": True, "widen_rho": 1.0, "k": 5},
    "screened": {"rho_threshold": 0.0, "screen": True, "redispatch": True, "shift_confirm": 2},
    "shipped+screen": {"screen": True},
    "guarded": {"screen": True, "redispatch": True, "guard_limit": 0.5, "guard_rho": 2.0, "guard_remedy": 0.3},
}


def _raise(exc: Exception):
    def simulate(action, *args, **kwargs):
        raise exc

    return simulate


def _ending(real, only_do_nothing: bool, do_nothing):
    def simulate(action, *args, **kwargs):
        sim_obs, reward, done, info = real(action, *args, **kwargs)
        return sim_obs, reward, done or not only_do_nothing or action == do_nothing, info

    return simulate


def _nan_forecast(real):
    def simulate(action, *args, **kwargs):
        sim_obs, reward, done, info = real(action, *args, **kwargs)
        return SimpleNamespace(rho=np.full_like(np.asarray(sim_obs.rho), np.nan)), reward, done, info

    return simulate


def mutate(obs, rng: np.random.Generator, do_nothing) -> list[str]:
    """Break ``obs`` (a copy) in 1-3 random ways; the names of what was done."""
    n_line, done = obs.rho.size, []
    kinds = ["nan_rho", "inf_rho", "high_rho", "simulate_raises", "no_forecast", "simulate_nan", "do_nothing_ends",
             "everything_ends", "all_cooldown", "lines_disconnected", "random_topology", "maintenance_now",
             "policy_raises"]  # fmt: skip
    for kind in rng.choice(kinds, size=int(rng.integers(1, 4)), replace=False):
        done.append(str(kind))
        lines = rng.choice(n_line, size=int(rng.integers(1, 4)), replace=False)
        if kind == "nan_rho":
            obs.rho[lines] = np.nan
        elif kind == "inf_rho":
            obs.rho[lines] = np.inf
        elif kind == "high_rho":
            obs.rho[lines] = 1.0 + rng.random(lines.size)
        elif kind == "simulate_raises":
            obs.simulate = _raise(RuntimeError("fuzz: backend crashed"))
        elif kind == "no_forecast":
            obs.simulate = _raise(NoForecastAvailable("fuzz: no forecast"))
        elif kind == "simulate_nan":
            obs.simulate = _nan_forecast(obs.simulate)
        elif kind in ("do_nothing_ends", "everything_ends"):
            obs.simulate = _ending(obs.simulate, kind == "do_nothing_ends", do_nothing)
        elif kind == "all_cooldown":
            obs.time_before_cooldown_sub[:] = 3
            obs.time_before_cooldown_line[:] = 3
        elif kind == "lines_disconnected":
            obs.line_status[lines] = False
            obs.rho[lines] = 0.0
            obs.topo_vect[obs.line_or_pos_topo_vect[lines]] = -1
            obs.topo_vect[obs.line_ex_pos_topo_vect[lines]] = -1
        elif kind == "random_topology":
            connected = obs.topo_vect > 0
            obs.topo_vect[connected] = rng.integers(1, 3, size=int(connected.sum()))
        elif kind == "maintenance_now":
            obs.time_next_maintenance[lines] = rng.integers(0, 3, size=lines.size)
            obs.duration_next_maintenance[lines] = 12
    return done


@dataclass
class Report:
    cases: int = 0
    exceptions: int = 0
    illegal: int = 0
    ambiguous: int = 0
    uncounted: int = 0
    act_ms: list = field(default_factory=list)
    slowest: str = ""
    budget_ms: float = 0.0
    failures: list = field(default_factory=list)

    def summary(self) -> dict:
        ms = np.asarray(self.act_ms or [0.0])
        return {
            "cases": self.cases, "exceptions": self.exceptions, "illegal": self.illegal,
            "ambiguous": self.ambiguous, "uncounted": self.uncounted, "act_p50_ms": float(np.median(ms)),
            "act_max_ms": float(ms.max()), "slowest": self.slowest, "budget_ms": self.budget_ms,
            "failures": self.failures[:10],
        }  # fmt: skip


def one_case(report: Report, agents: dict, rng: np.random.Generator) -> None:
    name = CASE14 if rng.random() < 0.9 else TRACK1
    e, config = env(name), str(rng.choice(list(CONFIGS)))
    if (name, config) not in agents:
        opponent = Opponent.from_env(e)  # the guard's (track 1); None elsewhere
        agents[name, config] = load_agent(e.action_space, MODELS / name, CONFIGS[config], opponent=opponent)
    agent = agents[name, config]
    e.set_id(int(rng.integers(0, 2)))
    obs = e.reset(seed=int(rng.integers(0, 100)))
    for _ in range(int(rng.integers(0, 60))):
        obs, _, over, _ = e.step(e.action_space({}))
        if over:
            obs = e.reset(seed=int(rng.integers(0, 100)))
    pristine, broken = obs, obs.copy()
    kinds = mutate(broken, rng, e.action_space({}))
    if "policy_raises" in kinds:
        saved, agent.policy.scores = agent.policy.scores, _raise(ValueError("fuzz: policy failed"))
    agent.reset(broken)
    report.cases += 1
    try:
        start = time.perf_counter()
        action = agent.act(broken, 0.0, False)
        ms = (time.perf_counter() - start) * 1000.0
        if ms > max(report.act_ms, default=0.0):
            report.slowest = f"{name}/{config} {kinds}: {agent.last_label}"
        report.act_ms.append(ms)
    except Exception as exc:  # the one thing that must never happen
        report.exceptions += 1
        report.failures.append(f"{name}/{config} {kinds}: act raised {exc!r}")
        return
    finally:
        if "policy_raises" in kinds:
            agent.policy.scores = saved
    report.budget_ms = max(report.budget_ms, agent.evaluate.budget.max_ms or 0.0)
    judge(report, agent, pristine, action, f"{name}/{config} {kinds}", kinds)


def judge(report: Report, agent, pristine, action, where: str, kinds: list[str]) -> None:
    if not isinstance(action, BaseAction) or action.is_ambiguous()[0]:
        report.ambiguous += 1
        report.failures.append(f"{where}: returned {type(action).__name__} (ambiguous or not an action)")
        return
    _, _, _, info = pristine.simulate(action)
    if info["is_illegal"]:
        report.illegal += 1
        report.failures.append(f"{where}: illegal {agent.last_label}")
    raised = {"simulate_raises", "no_forecast"} & set(kinds)
    searched = agent.step_records[-1]["n_simulate"] > 0
    if (raised and searched and agent.n_exceptions == 0) or ("policy_raises" in kinds and agent.n_searches and
                                                               agent.n_fallbacks == 0):  # fmt: skip
        report.uncounted += 1
        report.failures.append(f"{where}: a failure was not counted ({agent.last_label})")


def fuzz(cases: int, seed: int = 0) -> dict:
    """Run ``cases`` fuzz cases (seeded) and return the summary."""
    rng, report, agents = np.random.default_rng(seed), Report(), {}
    for _ in range(cases):
        one_case(report, agents, rng)
    return report.summary()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, default=1000, help="number of fuzz cases (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the case generator (default 0)")
    p.add_argument("--json", default=None, help="also write the summary to this file")
    ns = p.parse_args(argv)
    summary = fuzz(ns.cases, ns.seed)
    print(json.dumps(summary, indent=2))
    if ns.json:
        Path(ns.json).write_text(json.dumps(summary, indent=2) + "\n")
    bad = summary["exceptions"] + summary["illegal"] + summary["ambiguous"] + summary["uncounted"]
    return 1 if bad else 0


if __name__ == "__main__":
    import logging
    import warnings

    warnings.filterwarnings("ignore")
    logging.disable(logging.CRITICAL)
    sys.exit(main())
