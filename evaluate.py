"""Score a submission locally the way the L2RPN 2020 competition does, next to do-nothing on the same seeds.

The score is grid2op's ``ScoreL2RPN2020`` (the competition's rescaled operational cost: -100 is a blackout at
step 0, 0 is do-nothing, 80 is the reconnect-lines reference without overflow disconnections, 100 is the
minimum-losses bound). That class caches its do-nothing statistics inside the environment folder and never
checks which seeds produced them, so every run here scores a private copy of the folder: the baseline is always
recomputed on exactly the seeds asked for, and grid2op's own (bundled) folders are never written to.

Episode ``i`` of a scoring run plays the ``i``-th scenario of the environment, and grid2op names episode logs by
scenario, so seeds are scored in rounds of at most one seed per scenario.

Besides the command line (``python evaluate.py --help``) the module exposes :func:`evaluate`, with the signature
of the l2rpn-baselines ``evaluate`` functions.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import itertools
import json
import shutil
import sys
import tempfile
import time
import warnings
import zipfile
from contextlib import ExitStack
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from tqdm import tqdm

from training import scenarios  # env making and the project's one seed policy (no torch involved)
from training.scenarios import RESERVED, TRAIN_SEED_START

REPO = Path(__file__).resolve().parent
DEFAULT_SUBMISSION = REPO / "submission"
DEFAULT_ENV = "l2rpn_neurips_2020_track1"
DEFAULT_SEEDS = list(range(10))
_loaded = itertools.count()


class UserError(Exception):
    """Bad input from the user: reported as one line, without a traceback."""


# ---------------------------------------------------------------------------------------------------------------
# seeds
# ---------------------------------------------------------------------------------------------------------------
def parse_seeds(tokens: list[str]) -> list[int]:
    """``["0", "3-5", "7,8"]`` -> ``[0, 3, 4, 5, 7, 8]``; refuses reserved and negative seeds."""
    seeds: list[int] = []
    for token in (t for raw in tokens for t in raw.split(",") if t):
        try:
            low, _, high = token.partition("-")
            first, last = int(low), int(high or low)
        except ValueError:
            raise UserError(f"bad seed {token!r}: use integers (3) or inclusive ranges (0-9)") from None
        if last < first:
            raise UserError(f"bad seed range {token!r}: the end is before the start")
        seeds.extend(range(first, last + 1))
    if not seeds:
        raise UserError("no seeds given")
    check_seeds(seeds)
    return seeds


def check_seeds(seeds: list[int]) -> None:
    if any(s < 0 for s in seeds):
        raise UserError("seeds must be >= 0")
    reserved = [s for s in seeds if s in RESERVED]
    if reserved:
        raise UserError(
            f"seeds {RESERVED.start}-{RESERVED.stop - 1} are reserved for the final evaluation "
            f"(got {reserved[:5]}{'...' if len(reserved) > 5 else ''}); use 0-99 for local evaluation"
        )
    if any(s >= TRAIN_SEED_START for s in seeds):
        print(
            f"warning: seeds >= {TRAIN_SEED_START} are training/validation seeds; scores on them are optimistic",
            file=sys.stderr,
        )


# ---------------------------------------------------------------------------------------------------------------
# environments
# ---------------------------------------------------------------------------------------------------------------
def make_env(dataset: str | Path, test: bool = False) -> Any:
    """``grid2op.make`` with the LightSim backend (always: the submission is tuned and timed on it)."""
    return scenarios.make_env(str(dataset), test=test)


def env_sources(name: str, mix: str | None) -> list[tuple[str | None, Path]]:
    """(mix name or None, folder) for each environment to score: one, or every mix of a multi-mix env."""
    from grid2op.Environment import MultiMixEnvironment

    env = open_named_env(name)
    try:
        if not isinstance(env, MultiMixEnvironment):
            if mix is not None:
                raise UserError(f"--mix given but {name} is not a multi-mix environment")
            return [(None, Path(env.get_path_env()))]
        mixes = {m: Path(e.get_path_env()) for m, e in env.items()}
    finally:
        env.close()
    if mix is None:
        return list(mixes.items())
    if mix not in mixes:
        raise UserError(f"{name} has no mix {mix!r}; its mixes are {', '.join(mixes)}")
    return [(mix, mixes[mix])]


def open_named_env(name: str) -> Any:
    """A folder path, a bundled test env (``test=True``), or a full dataset already downloaded."""
    import grid2op

    if Path(name).exists():
        return make_env(Path(name).resolve())
    if name in grid2op.list_available_test_env():
        return make_env(name, test=True)
    if (Path(grid2op.get_current_local_dir()) / name).is_dir():
        return make_env(name)
    raise UserError(
        f"unknown environment {name!r}: not a folder, not a bundled test env "
        f"({', '.join(grid2op.list_available_test_env())}), and not downloaded to {grid2op.get_current_local_dir()}"
    )


def private_env(source: Path, workdir: Path) -> Any:
    """The env made from a fresh copy of ``source`` (no cached statistics), so scoring never writes to it."""
    copy = workdir / source.name
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("_statistics*", "__pycache__"))
    return make_env(copy)


# ---------------------------------------------------------------------------------------------------------------
# the submission
# ---------------------------------------------------------------------------------------------------------------
def submission_dir(path: str | Path, stack: ExitStack) -> Path:
    """The submission package folder: ``path`` itself, or the ``submission/`` folder of an extracted zip."""
    path = Path(path).resolve()
    if path.is_file() and zipfile.is_zipfile(path):
        root = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sas_submission_")))
        with zipfile.ZipFile(path) as archive:
            archive.extractall(root)
        path = root / "submission"
        if not path.is_dir():
            raise UserError("the zip has no submission/ folder at its root (it should also hold 'metadata')")
    elif (path / "submission" / "__init__.py").is_file():
        path = path / "submission"  # a repository or an unzipped bundle
    if not (path / "__init__.py").is_file():
        raise UserError(f"no submission package at {path} (expected a folder with __init__.py, or a zip)")
    return path


def import_submission(path: Path) -> ModuleType:
    """Import the package in ``path`` under a private name, so it never clashes with an imported ``submission``."""
    name = f"_evaluated_submission_{next(_loaded)}"
    spec = importlib.util.spec_from_file_location(name, path / "__init__.py", submodule_search_locations=[str(path)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise UserError(f"cannot import the submission at {path}: {exc!r}") from exc
    if not callable(getattr(module, "make_agent", None)):
        raise UserError(f"the submission at {path} has no make_agent(env, this_directory_path)")
    return module


def build_agent(module: ModuleType, env: Any, path: Path, k: int | None = None) -> Any:
    """``make_agent(env, path)``, or the loader with K overridden when ``k`` is given."""
    try:
        if k is None:
            return module.make_agent(env, str(path))
        loader = importlib.import_module(f"{module.__name__}.loader")
        model = loader.find_model(env.action_space, path)
        return loader.load_agent(env.action_space, model, overrides={"k": k})
    except ModuleNotFoundError as exc:
        raise UserError(f"--k needs a SAS submission (with loader.py); {path} has none") from exc
    except Exception as exc:
        raise UserError(f"the submission failed to build its agent: {exc}") from exc


def recording_agent_class() -> type:
    """Built lazily so that ``--help`` and seed errors do not pay for importing grid2op."""
    from grid2op.Agent import BaseAgent

    class RecordingAgent(BaseAgent):
        """Forwards to the submission's agent and keeps, per episode, act() wall times and simulate calls.

        The Runner (one process) calls ``reset`` at the start of every episode, in order.
        """

        def __init__(self, agent: Any) -> None:
            super().__init__(agent.action_space)
            self.agent = agent
            self.episodes: list[dict] = []

        def reset(self, obs: Any) -> None:
            self.agent.reset(obs)
            self.episodes.append({"act_seconds": [], "n_simulate": None})

        def seed(self, seed: int) -> Any:
            return self.agent.seed(seed)

        def act(self, observation: Any, reward: float, done: bool = False) -> Any:
            start = time.perf_counter()
            action = self.agent.act(observation, reward, done)
            episode = self.episodes[-1]
            episode["act_seconds"].append(time.perf_counter() - start)
            episode["n_simulate"] = getattr(self.agent, "n_simulate", None)
            return action

    return RecordingAgent


# ---------------------------------------------------------------------------------------------------------------
# scoring
# ---------------------------------------------------------------------------------------------------------------
def score_section(mix: str | None, source: Path, seeds: list[int], submission: dict, max_step: int, bar: tqdm) -> list:
    """Every seed on one environment (or mix), in rounds of at most one seed per scenario."""
    probe = make_env(source)
    try:
        n_scenarios = len(probe.chronics_handler.available_chronics())
    finally:
        probe.close()
    episodes = []
    for start in range(0, len(seeds), n_scenarios):
        with tempfile.TemporaryDirectory(prefix="sas_eval_") as tmp:
            env = private_env(source, Path(tmp))
            try:
                episodes += score_round(env, seeds[start : start + n_scenarios], submission, max_step, bar)
            finally:
                env.close()
    for episode in episodes:
        episode["mix"] = mix
    return episodes


def score_round(env: Any, seeds: list[int], submission: dict, max_step: int, bar: tqdm) -> list[dict]:
    """Do-nothing and the submission on the same seeds; episode ``i`` plays scenario ``i``."""
    from grid2op.utils import ScoreL2RPN2020

    # build the agent first: a submission without a model for this grid fails before the baseline is paid for
    agent = recording_agent_class()(build_agent(submission["module"], env, submission["path"], submission["k"]))
    bar.set_postfix_str("do-nothing baseline")
    score = ScoreL2RPN2020(
        env,
        nb_scenario=len(seeds),
        env_seeds=seeds,
        agent_seeds=seeds,
        max_step=max_step,
        add_nb_highres_sim=True,
        verbose=0,
    )
    bar.set_postfix_str("submission")
    scores, survived, totals, highres = score.get(agent, nb_process=1)
    if len(agent.episodes) != len(seeds):
        raise RuntimeError(f"recorded {len(agent.episodes)} episodes for {len(seeds)} seeds")
    bar.update(len(seeds))
    dn_meta, dn_act_ms = score.stat_dn.get_metadata(), do_nothing_act_ms(env)
    records = []
    for i, seed in enumerate(seeds):
        record = {"scenario": str(dn_meta[str(i)]["scenario_name"]), "seed": seed, "score": float(scores[i])}
        record |= {"steps": int(survived[i]), "total_steps": int(totals[i])}
        # the do-nothing statistics store one observation per step plus the initial one
        record["do_nothing_steps"] = int(dn_meta[str(i)]["nb_step"]) - 1
        record |= act_stats(agent.episodes[i], int(highres[i]))
        records.append(record | {"do_nothing_act_ms": dn_act_ms})
    return records


def act_stats(episode: dict, highres_calls: int) -> dict:
    """Simulate calls per act() (the agent's own count, else grid2op's) and act() wall-time percentiles."""
    ms = np.asarray(episode["act_seconds"]) * 1000.0
    n_simulate = highres_calls if episode["n_simulate"] is None else int(episode["n_simulate"])
    return {
        "simulate_per_step": n_simulate / max(len(ms), 1),
        "act_p50_ms": float(np.percentile(ms, 50)) if len(ms) else 0.0,
        "act_p99_ms": float(np.percentile(ms, 99)) if len(ms) else 0.0,
    }


def do_nothing_act_ms(env: Any, repeats: int = 200) -> float:
    """Median act() time of grid2op's DoNothingAgent (it never simulates: 0 simulate calls per step)."""
    from grid2op.Agent import DoNothingAgent

    agent, obs = DoNothingAgent(env.action_space), env.reset(seed=0)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        agent.act(obs, 0.0, False)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000.0)


def summarize(episodes: list[dict]) -> dict:
    def mean(key: str) -> float:
        return float(np.mean([e[key] for e in episodes]))

    return {
        "mean_score": mean("score"),
        "mean_steps": mean("steps"),
        "mean_total_steps": mean("total_steps"),
        "mean_simulate_per_step": mean("simulate_per_step"),
        "mean_act_p50_ms": mean("act_p50_ms"),
        "mean_act_p99_ms": mean("act_p99_ms"),
        "mean_do_nothing_steps": mean("do_nothing_steps"),
        "do_nothing": {
            "mean_score": 0.0,  # the score is rescaled so that do-nothing scores 0
            "mean_steps": mean("do_nothing_steps"),
            "simulate_per_step": 0.0,
            "act_p50_ms": mean("do_nothing_act_ms"),
        },
    }


# ---------------------------------------------------------------------------------------------------------------
# reporting
# ---------------------------------------------------------------------------------------------------------------
COLUMNS = ["scenario", "seed", "score", "steps/total", "do-nothing", "sim/step", "act p50 ms", "act p99 ms"]


def table(title: str, episodes: list[dict], summary: dict) -> str:
    rows = [
        [
            e["scenario"],
            str(e["seed"]),
            f"{e['score']:.2f}",
            f"{e['steps']}/{e['total_steps']}",
            str(e["do_nothing_steps"]),
            f"{e['simulate_per_step']:.2f}",
            f"{e['act_p50_ms']:.2f}",
            f"{e['act_p99_ms']:.2f}",
        ]
        for e in episodes
    ]
    s = summary
    rows.append(
        [
            "mean",
            "",
            f"{s['mean_score']:.2f}",
            f"{s['mean_steps']:.1f}/{s['mean_total_steps']:.1f}",
            f"{s['mean_do_nothing_steps']:.1f}",
            f"{s['mean_simulate_per_step']:.2f}",
            f"{s['mean_act_p50_ms']:.2f}",
            f"{s['mean_act_p99_ms']:.2f}",
        ]
    )
    widths = [max(len(r[c]) for r in [COLUMNS, *rows]) for c in range(len(COLUMNS))]
    line = lambda r: "  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True))  # noqa: E731
    rule = "-" * len(line(COLUMNS))
    dn = s["do_nothing"]
    foot = f"do-nothing: score 0 by definition, 0 simulate calls per step, act p50 {dn['act_p50_ms']:.4f} ms"
    return "\n".join([title, rule, line(COLUMNS), rule, *map(line, rows[:-1]), rule, line(rows[-1]), rule, foot])


def write_plot(episodes: list[dict], path: Path, title: str) -> None:
    """Steps survived per episode (bars) against do-nothing, with each episode's length as a tick."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(episodes))
    labels = [f"{e['mix'] + '/' if e['mix'] else ''}{e['scenario']}\nseed {e['seed']}" for e in episodes]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.8 * len(episodes) + 2), 4.5))
    ax.bar(x - 0.2, [e["steps"] for e in episodes], 0.4, label="submission")
    ax.bar(x + 0.2, [e["do_nothing_steps"] for e in episodes], 0.4, label="do-nothing")
    ax.scatter(x, [e["total_steps"] for e in episodes], marker="_", s=400, color="black", label="episode length")
    ax.set(xticks=x, ylabel="steps survived", title=title)
    ax.set_xticklabels(labels, fontsize=7)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    add = parser.add_argument
    add(
        "--submission",
        default=str(DEFAULT_SUBMISSION),
        help="submission package folder, or the zip to upload (root 'metadata' + 'submission/').\n"
        f"Default: this repository's {DEFAULT_SUBMISSION.name}/ folder.",
    )
    add(
        "--env",
        default=DEFAULT_ENV,
        help="grid2op bundled test env name (made with test=True), a full dataset already downloaded\n"
        f"(e.g. l2rpn_neurips_2020_track1_small), or a dataset folder. Default: {DEFAULT_ENV}.",
    )
    add(
        "--mix",
        default=None,
        help="for a multi-mix env (l2rpn_neurips_2020_track2: x1, x2.5), the mix to score;\n"
        "default: every mix in turn, each with its own table.",
    )
    add(
        "--seeds",
        nargs="+",
        default=None,
        metavar="SEED",
        help="env and agent seeds, one episode each: integers and inclusive ranges ('0 1 2', '0-9').\n"
        f"Default: 0-9. {RESERVED.start}-{RESERVED.stop - 1} are reserved and refused; "
        f">= {TRAIN_SEED_START} are training/validation seeds (warned).",
    )
    add(
        "--max-step",
        type=int,
        default=None,
        metavar="N",
        help="stop every episode after N steps (do-nothing is cut the same way). Default: whole episodes.",
    )
    add("--json", default=None, metavar="OUT", help="also write the per-episode figures and summary to this JSON file.")
    add("--plot", default=None, metavar="OUT.png", help="also draw steps survived per episode against do-nothing.")
    add(
        "--k",
        type=int,
        default=None,
        metavar="K",
        help="override the model config's K (policy top-K actions simulated when the grid is at risk).",
    )
    return parser


def validate(args: argparse.Namespace) -> list[int]:
    if args.max_step is not None and args.max_step <= 0:
        raise UserError(f"--max-step must be > 0, got {args.max_step}")
    if args.k is not None and args.k < 0:
        raise UserError(f"--k must be >= 0, got {args.k}")
    if args.seeds is None:
        check_seeds(DEFAULT_SEEDS)
        return list(DEFAULT_SEEDS)
    return parse_seeds(args.seeds)


def run(args: argparse.Namespace, stack: ExitStack) -> dict:
    """Score every section (env or mix), print one table each, and return the report that --json writes."""
    seeds = validate(args)
    path = submission_dir(args.submission, stack)
    submission = {"module": import_submission(path), "path": path, "k": args.k}
    sources = env_sources(args.env, args.mix)
    report = {
        "env": args.env,
        "mix": sources[0][0] if len(sources) == 1 else None,
        "submission": str(Path(args.submission).resolve()),
        "seeds": seeds,
        "max_step": args.max_step,
        "k": args.k,
        "episodes": [],
    }
    with tqdm(total=len(seeds) * len(sources), desc="episodes", unit="ep", file=sys.stderr) as bar:
        for mix, source in sources:
            episodes = score_section(mix, source, seeds, submission, args.max_step or -1, bar)
            report["episodes"] += episodes
            if len(sources) > 1:
                report.setdefault("mixes", {})[mix] = summarize(episodes)
            title = f"{args.env}{f' / mix {mix}' if mix else ''}"
            tqdm.write(f"\n{table(title, episodes, summarize(episodes))}\n", file=sys.stdout)
    report["summary"] = summarize(report["episodes"])
    return report


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.filterwarnings("ignore", module=r"(grid2op|lightsim2grid)(\.|$)")
    try:
        with ExitStack() as stack:
            report = run(args, stack)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    if args.plot:
        write_plot(report["episodes"], Path(args.plot), f"{args.env}: steps survived vs do-nothing")
    return 0


# ---------------------------------------------------------------------------------------------------------------
# l2rpn-baselines interface
# ---------------------------------------------------------------------------------------------------------------
def evaluate(
    env: Any,
    load_path: str = ".",
    logs_path: str | None = None,
    nb_episode: int = 1,
    nb_process: int = 1,
    max_steps: int = -1,
    verbose: bool = False,
    save_gif: bool = False,
    **kwargs: Any,
) -> list:
    """Run the submission at ``load_path`` (folder or zip) on ``env`` with grid2op's Runner, seeds 0..nb_episode-1.

    Logs go to ``logs_path`` when given. Returns the Runner's results, one
    ``(chronics id, chronics name, cumulative reward, steps played, episode length)`` per episode.
    ``kwargs`` may hold ``k`` (override the config's K); other keys are ignored with a warning.
    """
    from grid2op.Runner import Runner

    if save_gif:
        warnings.warn(
            "save_gif is not supported here (it needs grid2op's plotting extras); no gif is written", stacklevel=2
        )
    unknown = set(kwargs) - {"k"}
    if unknown:
        warnings.warn(f"evaluate() ignores the arguments {sorted(unknown)}", stacklevel=2)
    seeds = list(range(nb_episode))
    with ExitStack() as stack:
        path = submission_dir(load_path, stack)
        agent = build_agent(import_submission(path), env, path, kwargs.get("k"))
        runner = Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent)
        results = runner.run(
            nb_episode=nb_episode,
            nb_process=nb_process,
            path_save=logs_path,
            max_iter=max_steps,
            env_seeds=seeds,
            agent_seeds=seeds,
            pbar=verbose,
        )
    if verbose:
        for _, name, reward, played, total, *_ in results:
            print(f"scenario {name}: {played}/{total} steps, cumulative reward {reward:.1f}")
    return results


if __name__ == "__main__":
    sys.exit(main())
