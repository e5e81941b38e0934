"""Verify an unzipped submission from a fresh interpreter: what ``make_submission.py`` runs in its child process.

    python -P verify_submission.py UNZIP_DIR N_STEPS ENV [ENV ...]      # ENV: a bundled test env, or track2/MIX

It must not see this repository: ``make_submission.py`` runs it with ``-P`` (no script folder on ``sys.path``) and
PYTHONPATH holding only ``UNZIP_DIR``, so ``submission`` is the unzipped copy (checked). For each env it builds the
agent with ``make_agent``, plays ``N_STEPS`` steps (every action a grid2op action, unambiguous and legal), then
fast-forwards with do-nothing to the first step a line reaches rho 0.95 and makes the agent act there (a quiet
grid never makes it search, and a broken search must show here, not on Codalab); any fallback or caught exception
fails the env. The last line of stdout is ``VERIFY-RESULT`` and a JSON report; the exit status is 1 if any env failed.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Any

CRITICAL_RHO = 0.95


def check(name: str, unzip: Path, n_steps: int) -> dict:
    """Build the agent on env ``name`` (``base`` or ``base/mix``) and play it; raises on the first problem."""
    import grid2op
    from grid2op.Action import BaseAction
    from grid2op.Agent import BaseAgent
    from lightsim2grid import LightSimBackend

    from submission import make_agent

    base, _, mix = name.partition("/")
    made = grid2op.make(base, test=True, backend=LightSimBackend())
    env = made[mix] if mix else made  # keep `made` alive: a multi-mix env closes its mixes when collected
    agent = make_agent(env, str(unzip / "submission"))
    if not isinstance(agent, BaseAgent):
        raise TypeError(f"make_agent returned {type(agent).__name__}, not a grid2op BaseAgent")
    obs, reward, done = env.reset(), 0.0, False
    for step in range(n_steps):
        act = agent.act(obs, reward, done)
        if not isinstance(act, BaseAction):
            raise TypeError(f"step {step}: act() returned {type(act).__name__}, not a grid2op action")
        ambiguous, why = act.is_ambiguous()
        if ambiguous:
            raise ValueError(f"step {step}: act() returned an ambiguous action: {why}")
        obs, reward, done, info = env.step(act)
        if info["is_illegal"]:
            raise ValueError(f"step {step}: act() returned an illegal action: {act}")
        if done:
            obs, reward, done = env.reset(), 0.0, False
    searched = search_once(env, agent, obs)
    fallbacks, errors = getattr(agent, "n_fallbacks", 0), getattr(agent, "n_exceptions", 0)
    if fallbacks or errors:
        trace = getattr(agent, "first_traceback", None) or ""
        raise RuntimeError(f"the agent fell back {fallbacks} times and caught {errors} exceptions:\n{trace}")
    return {"env": name, "agent": type(agent).__name__, "steps": n_steps, "searched": searched}


def search_once(env: Any, agent: Any, obs: Any, max_steps: int = 1000) -> str:
    """Fast-forward with do-nothing to the first critical step and let the agent act there."""
    searches = getattr(agent, "n_searches", None)
    for _ in range(max_steps):
        if obs.rho.max() >= CRITICAL_RHO:
            act = agent.act(obs, 0.0, False)
            _, _, _, info = env.step(act)
            if info["is_illegal"] or act.is_ambiguous()[0]:
                raise ValueError(f"act() returned an illegal or ambiguous action at a critical state: {act}")
            if searches is not None and agent.n_searches == searches:
                raise RuntimeError(f"the agent did not search at a critical state (max rho {obs.rho.max():.3f})")
            return "yes"
        obs, _, done, _ = env.step(env.action_space({}))
        if done:
            break
    return "no critical state"


def main(argv: list[str]) -> int:
    warnings.filterwarnings("ignore")
    unzip, n_steps, names = Path(argv[0]).resolve(), int(argv[1]), argv[2:]
    import submission

    where = Path(submission.__file__).resolve()
    if unzip not in where.parents:
        sys.exit(f"imported submission from {where}, not from the unzipped folder {unzip}")
    results, failed = [], False
    for name in names:
        try:
            results.append({"ok": True, **check(name, unzip, n_steps)})
        except Exception as exc:
            results.append({"ok": False, "env": name, "error": f"{type(exc).__name__}: {exc}"})
            failed = True
    print("VERIFY-RESULT " + json.dumps({"submission": str(where.parent), "results": results}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
