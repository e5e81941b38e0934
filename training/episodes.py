"""The episodes ES trains and validates on (issue 10, item 2): short ones that start just before a critical moment.

Whole episodes rarely discriminate: the shipped agent survives most of them whatever θ, so the returns of one
generation barely differ. Here an episode is drawn as a time series, an env seed (which also seeds the opponent and
any random maintenance) and a random start offset inside the series; do-nothing plays from the start of the series
and, past the offset, scans for the first critical moment: an overload (max rho at the agent's threshold), a line
lost (an attack, maintenance, a trip) or the game ending at the next step. The episode hands over to the agent
``lead`` steps before that moment, and the agent plays ``horizon`` steps from there. Both halves are a pure function
of the spec: the do-nothing prefix replays identically (same seed, same actions from the same reset), so the state
at hand-over is the one the scan saw, in any worker, on any retry. A draw whose scan finds no critical moment is
not used.

Validation uses the same recipe on seeds >= 50000, fixed for a run; training draws seeds in [seed, 50000).

``--episodes random`` hands over at the drawn offset itself; a draw whose do-nothing prefix ends the game before it
(the agent would play nothing, and both members of a pair would return 0) is not used either.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from training.scenarios import VALIDATION_SEED_START

#: draws per wanted episode before ``harvest`` gives up (a grid that is never critical has nothing to train on)
MAX_DRAWS_PER_EPISODE = 20


class EpisodeSpec(NamedTuple):
    """One training or validation episode; both members of a mirrored pair play the same spec. Steps count from
    the start of the time series: grid2op's "init ts" reset option is not used, because an episode reset with it
    depends on the episodes the env played before (measured on track 1: the same seed and offset ended at step
    188, 140, then 4 on three consecutive resets); the offset is played by do-nothing instead, which replays
    exactly."""

    scenario: int  # index of the time series ("time serie id") within its mix
    seed: int  # env seed (>= 10000: training; >= 50000: validation)
    start: int  # do-nothing steps before a critical-moment scan begins (a random offset into the series)
    max_steps: int  # episode length cap ("max step"), from the start of the series
    mix: str | None = None  # mix name for a multimix env, None for a plain env
    warmup: int = 0  # do-nothing steps before the agent takes over (not counted in the return)
    drawn: bool = False  # its maintenance plan drawn from the env seed (training/maintenance.py), not the dataset's


def reset(env: Any, spec: EpisodeSpec) -> Any:
    """``env.reset`` for ``spec``: its time series, seed and length."""
    options = {"time serie id": int(spec.scenario), "max step": int(spec.max_steps)}
    return env.reset(seed=int(spec.seed), options=options)


def first_critical_step(env: Any, spec: EpisodeSpec, rho_threshold: float, scan: int) -> int | None:
    """The step (from the start of the series) of the first critical observation that do-nothing meets within
    ``scan`` steps after ``spec.start`` (see the module docstring), or None when there is none (or the series
    ends first)."""
    obs, do_nothing = reset(env, spec._replace(max_steps=spec.start + scan + 1)), env.action_space({})
    for _ in range(spec.start):
        obs, _, done, _ = env.step(do_nothing)
        if done:
            return None
    status = np.asarray(obs.line_status, dtype=bool)
    for t in range(spec.start, spec.start + scan):
        if float(np.max(obs.rho)) >= rho_threshold:
            return t
        obs, _, done, info = env.step(do_nothing)
        if done:  # at step t do-nothing ends the game: the agent must act there
            return t if info.get("exception") else None
        now = np.asarray(obs.line_status, dtype=bool)
        if info.get("opponent_attack_line") is not None or np.any(status & ~now):
            return t + 1
        status = now
    return None


def draw_specs(
    rng: np.random.Generator, counts: dict, n: int, steps: int, low: int, high: int, drawn: bool = False
) -> list[EpisodeSpec]:
    """``n`` episode specs: a random mix, time series, env seed in [low, high) and start offset; the agent plays
    ``steps`` steps from the offset (``warmup`` = ``start``), or a scan looks that far for a critical moment.
    ``drawn``: the episodes draw their maintenance plan from their seed (``EpisodeSpec.drawn``)."""
    names = sorted(counts, key=str)
    specs = []
    for _ in range(n):
        mix = names[int(rng.integers(len(names)))]
        n_series, length = counts[mix]
        start = int(rng.integers(0, max(1, length - steps + 1)))
        series, seed = int(rng.integers(n_series)), int(rng.integers(low, high))
        specs.append(EpisodeSpec(series, seed, start, start + steps, mix, warmup=start, drawn=drawn))
    return specs


def first_in_batches(check: Any, draws: list[EpisodeSpec], wanted: int, accept: Any) -> tuple[list[EpisodeSpec], int]:
    """The first ``wanted`` specs ``accept(spec, result)`` makes of ``draws`` (None: the draw is not used), in
    order, and how many draws were checked. ``check(specs)`` gives one result per spec (a worker pool's, in spec
    order); draws are checked in batches of ``wanted``, so the choice does not depend on the number of workers."""
    found: list[EpisodeSpec] = []
    scanned = 0
    while len(found) < wanted and scanned < len(draws):
        batch = draws[scanned : scanned + wanted]
        scanned += len(batch)
        for spec, result in zip(batch, check(batch), strict=True):
            kept = accept(spec, result)
            if kept is not None and len(found) < wanted:
                found.append(kept)
    return found, scanned


def harvest(
    moments: Any, draws: list[EpisodeSpec], wanted: int, lead: int, horizon: int
) -> tuple[list[EpisodeSpec], int]:
    """The first ``wanted`` of ``draws`` that have a critical moment, as episodes handing over ``lead`` steps
    before it (or at the start of the series) and lasting ``horizon`` agent steps; and how many draws were scanned.
    ``moments(specs)`` gives each spec's :func:`first_critical_step` (see :func:`first_in_batches`)."""

    def hand_over(spec: EpisodeSpec, t: int | None) -> EpisodeSpec | None:
        if t is None:
            return None
        warmup = max(0, int(t) - lead)
        return spec._replace(warmup=warmup, max_steps=warmup + horizon)

    return first_in_batches(moments, draws, wanted, hand_over)


def keep_playable(playable: Any, draws: list[EpisodeSpec], wanted: int) -> tuple[list[EpisodeSpec], int]:
    """The first ``wanted`` of ``draws`` whose do-nothing prefix survives to the hand-over, in order; and how many
    draws were checked. ``playable(specs)`` gives a bool per spec (see :func:`first_in_batches`)."""
    return first_in_batches(playable, draws, wanted, lambda spec, ok: spec if ok else None)


def random_episodes(
    rng: np.random.Generator, counts: dict, playable: Any, n: int, args: Any
) -> tuple[list[EpisodeSpec], int]:
    """``n`` episodes of ``args.episode_steps`` agent steps from random offsets, on training seeds in
    ``[args.seed, 50000)``, each with a do-nothing prefix that survives to its offset; (specs, draws checked)."""
    drawn = getattr(args, "maintenance", "dataset") == "drawn"
    steps, high = args.episode_steps, VALIDATION_SEED_START
    draws = draw_specs(rng, counts, MAX_DRAWS_PER_EPISODE * n, steps, args.seed, high, drawn)
    specs, scanned = keep_playable(playable, draws, n)
    if len(specs) < n:
        raise RuntimeError(
            f"only {len(specs)} of {n} training draws outlived their do-nothing prefix ({scanned} checked)"
        )
    return specs, scanned


def random_validation_episodes(counts: dict, playable: Any, n: int, steps: int) -> list[EpisodeSpec]:
    """``n`` fixed validation episodes from random offsets (``--episodes random``): the first of
    :func:`random_validation_specs` whose do-nothing prefix survives to the hand-over."""
    specs, scanned = keep_playable(playable, random_validation_specs(counts, MAX_DRAWS_PER_EPISODE * n, steps), n)
    if len(specs) < n:
        raise RuntimeError(
            f"only {len(specs)} of {n} validation draws outlived their do-nothing prefix ({scanned} checked)"
        )
    return specs


def training_episodes(
    rng: np.random.Generator, counts: dict, moments: Any, n: int, args: Any
) -> tuple[list[EpisodeSpec], int]:
    """``n`` critical-moment episodes on training seeds in ``[args.seed, 50000)``; (specs, draws scanned).

    ``args``: ``lead``, ``episode_steps`` (the horizon), ``scan`` (steps a do-nothing scan looks ahead)."""
    drawn = getattr(args, "maintenance", "dataset") == "drawn"
    draws = draw_specs(rng, counts, MAX_DRAWS_PER_EPISODE * n, args.scan, args.seed, VALIDATION_SEED_START, drawn)
    specs, scanned = harvest(moments, draws, n, args.lead, args.episode_steps)
    if len(specs) < n:
        raise RuntimeError(
            f"only {len(specs)} of {n} training draws had a critical moment within {args.scan} do-nothing steps "
            f"({scanned} scanned): raise --scan, or train on --episodes random"
        )
    return specs, scanned


def validation_episodes(counts: dict, moments: Any, n: int, args: Any) -> list[EpisodeSpec]:
    """``n`` fixed critical-moment validation episodes: the j-th draw has seed 50000 + j; the same for every run
    with the same env and flags."""
    draws = random_validation_specs(counts, MAX_DRAWS_PER_EPISODE * n, args.scan)  # the same fixed draws
    specs, scanned = harvest(moments, draws, n, args.lead, args.episode_steps)
    if len(specs) < n:
        raise RuntimeError(f"only {len(specs)} of {n} validation draws had a critical moment ({scanned} scanned)")
    return specs


def random_validation_specs(counts: dict, n: int, steps: int) -> list[EpisodeSpec]:
    """Fixed validation draws from a random start: seeds 50000, 50001, …; the first ``m`` are the same for any
    ``n`` >= ``m``."""
    rng = np.random.default_rng(VALIDATION_SEED_START)
    specs = draw_specs(rng, counts, n, steps, VALIDATION_SEED_START, VALIDATION_SEED_START + 1)
    return [s._replace(seed=VALIDATION_SEED_START + j) for j, s in enumerate(specs)]
