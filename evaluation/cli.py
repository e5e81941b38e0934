"""The ``evaluate.py`` command line: parse, score and report (``reporting``), then write JSON, logs and pictures."""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

from training.scenarios import RESERVED, TRAIN_SEED_START

from .inputs import DEFAULT_ENV, DEFAULT_SEEDS, UserError, check_seeds, parse_seeds

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SUBMISSION = REPO / "submission"
DESCRIPTION = (
    "Score a submission locally the way the L2RPN 2020 competition does, next to do-nothing on the same seeds."
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=DESCRIPTION, formatter_class=argparse.RawTextHelpFormatter)
    add = parser.add_argument
    add(
        "--submission",
        nargs="+",
        default=[str(DEFAULT_SUBMISSION)],
        metavar="SUBMISSION",
        help="submission package folder, or the zip to upload (root 'metadata' + 'submission/').\n"
        "Several: each plays the same episodes against one do-nothing baseline (a paired comparison\n"
        "for the price of one baseline; --json then names one file per submission). Default: this\n"
        f"repository's {DEFAULT_SUBMISSION.name}/ folder.",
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
    add(
        "--json",
        nargs="+",
        default=None,
        metavar="OUT",
        help="also write the per-episode figures and summary to this JSON file (one per submission).",
    )
    add("--plot", default=None, metavar="OUT.png", help="also draw steps survived per episode against do-nothing.")
    add(
        "--logs",
        default=None,
        metavar="DIR",
        help="keep every episode in grid2op's format (EpisodeData, grid2viz) under DIR/[MIX/]seed_S/:\n"
        "submission/ and do-nothing/ (the Runner's files), agent_steps.json (the agent's record of\n"
        "every step) and timeline.png (max rho, overloads, actions, attacks, maintenance, game over).",
    )
    add(
        "--k",
        type=int,
        default=None,
        metavar="K",
        help="override the model config's K (policy top-K actions simulated when the grid is at risk).",
    )
    add(
        "--slow-clock",
        type=float,
        default=None,
        metavar="F",
        help="play as a machine F times slower would (F >= 1): the clock the agent's time budget reads\n"
        "runs F times fast (act() times are reported on it). A submission whose work budget binds\n"
        "before its time limit scores the same; one whose time limit binds may not.",
    )
    return parser


@contextmanager
def slowed_clock(factor: float) -> Iterator[None]:
    """``time.perf_counter`` running ``factor`` times fast while inside: every time budget (the agent's
    ``max_ms_per_step``) sees a machine ``factor`` times slower doing the same work."""
    real = time.perf_counter
    start = real()
    time.perf_counter = lambda: start + factor * (real() - start)
    try:
        yield
    finally:
        time.perf_counter = real


def validate(args: argparse.Namespace) -> list[int]:
    if args.max_step is not None and args.max_step <= 0:
        raise UserError(f"--max-step must be > 0, got {args.max_step}")
    if args.k is not None and args.k < 0:
        raise UserError(f"--k must be >= 0, got {args.k}")
    if args.slow_clock is not None and not args.slow_clock >= 1.0:
        raise UserError(f"--slow-clock must be >= 1 (how many times slower the machine is), got {args.slow_clock}")
    n = len(args.submission)
    if args.json is not None and len(args.json) != n:
        raise UserError(f"--json names {len(args.json)} file(s) for {n} submission(s): give one per submission")
    if n > 1 and args.plot is not None:  # --logs with several: score_and_report refuses it
        raise UserError(f"--plot is for one submission; {n} were given")
    if args.logs is not None and Path(args.logs).exists() and not Path(args.logs).is_dir():
        raise UserError(f"--logs {args.logs} exists and is not a folder")
    if args.seeds is None:
        check_seeds(DEFAULT_SEEDS)
        return list(DEFAULT_SEEDS)
    return parse_seeds(args.seeds)


def run(args: argparse.Namespace, stack: ExitStack) -> list[dict]:
    """Score every section and return the reports that --json writes, one per submission (with each episode's
    game over, if logged)."""
    from .reporting import score_and_report

    seeds = validate(args)
    logs = None if args.logs is None else Path(args.logs)
    if args.slow_clock is not None:
        stack.enter_context(slowed_clock(args.slow_clock))
    reports = score_and_report(args.submission, args.env, seeds, stack, args.mix, args.max_step, args.k, logs)
    for report in reports:
        report["slow_clock"] = args.slow_clock
    if logs is not None:
        draw_timelines(reports[0])
    return reports


def draw_timelines(report: dict) -> None:
    """timeline.png in every episode's logs folder; each episode's game over (None if it survived) in the report."""
    from .episodes import read_timeline
    from .plots import write_timeline
    from .scoring import AGENTS, STEPS_FILE

    for episode in report["episodes"]:
        folder = Path(episode["logs"])
        records = json.loads((folder / STEPS_FILE).read_text(encoding="utf-8"))["step_records"]
        timeline = read_timeline(folder / AGENTS[0], records)
        do_nothing = read_timeline(folder / AGENTS[1])
        where = f"{report['env']}{'/' + episode['mix'] if episode['mix'] else ''} {episode['scenario']}"
        title = (
            f"{where}, seed {episode['seed']}: {episode['steps']}/{episode['total_steps']} steps "
            f"(do-nothing {episode['do_nothing_steps']}), score {episode['score']:.2f}"
        )
        write_timeline(timeline, folder / "timeline.png", title, do_nothing)
        over = timeline.game_over
        episode["game_over"] = (
            None if over is None else {"step": over.step, "tripped": over.tripped, "cause": over.cause}
        )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.filterwarnings("ignore", module=r"(grid2op|lightsim2grid)(\.|$)")
    try:
        with ExitStack() as stack:
            reports = run(args, stack)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        for out, report in zip(args.json, reports, strict=True):
            Path(out).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    if args.plot:
        from .plots import write_summary

        write_summary(reports[0]["episodes"], Path(args.plot), f"{args.env}: steps survived vs do-nothing")
    return 0
