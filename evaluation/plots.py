"""Pictures (matplotlib, Agg, PNG): steps survived per episode, and one episode's timeline.

The timeline reads like the grid operator's log of the episode: max rho over the steps (do-nothing's beside it),
the number of overloaded and disconnected lines, then one row per kind of event (the agent's actions by kind,
the opponent's attacks, maintenance, overflow trips), and the game over with its cause as read from the logs.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure  # a bare Figure draws with Agg: no pyplot state, no backend switch
from matplotlib.ticker import MaxNLocator

from .episodes import Timeline

AGENT_KINDS = {  # kind -> (colour, marker), in the order of the rows
    "table": ("tab:blue", "o"),
    "reconnect": ("tab:green", "^"),
    "revert": ("tab:olive", "v"),
    "redispatch": ("tab:purple", "s"),
    "guard": ("tab:cyan", "s"),
    "fallback": ("tab:red", "X"),
    "action": ("tab:blue", "o"),  # a submission without a per-step record: any action but do-nothing
}


def write_summary(episodes: list[dict], path: Path, title: str) -> None:
    """Steps survived per episode (bars) against do-nothing, with each episode's length as a tick."""
    x = np.arange(len(episodes))
    labels = [f"{e['mix'] + '/' if e['mix'] else ''}{e['scenario']}\nseed {e['seed']}" for e in episodes]
    fig = Figure(figsize=(max(6.0, 0.8 * len(episodes) + 2), 4.5))
    ax = fig.subplots()
    ax.bar(x - 0.2, [e["steps"] for e in episodes], 0.4, label="submission")
    ax.bar(x + 0.2, [e["do_nothing_steps"] for e in episodes], 0.4, label="do-nothing")
    ax.scatter(x, [e["total_steps"] for e in episodes], marker="_", s=400, color="black", label="episode length")
    ax.set(xticks=x, ylabel="steps survived", title=title)
    ax.set_xticklabels(labels, fontsize=7)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def write_timeline(timeline: Timeline, path: Path, title: str, do_nothing: Timeline | None = None) -> None:
    """One episode's timeline picture (see the module docstring); ``do_nothing`` adds its max rho and end."""
    fig = Figure(figsize=(12, 7.5))
    rho_ax, count_ax, event_ax = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.3, 2.2]})
    end = max(timeline.steps, do_nothing.steps if do_nothing else 0) + 1
    draw_rho(rho_ax, timeline, do_nothing)
    draw_counts(count_ax, timeline)
    draw_events(event_ax, timeline)
    for ax in (rho_ax, count_ax, event_ax):
        for first, last, _ in timeline.attacks:
            ax.axvspan(first - 0.5, last + 0.5, color="tab:red", alpha=0.08, lw=0)
        if timeline.game_over:
            ax.axvline(timeline.game_over.step, color="black", lw=1.2)
    event_ax.set(xlim=(-0.5, end + 0.5), xlabel="step (5 minutes each)")
    event_ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    count_ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(title, fontsize=11)
    clauses = timeline.game_over.clauses if timeline.game_over else [f"no game over: all {timeline.steps} steps played"]
    text = "\n".join(textwrap.fill(c, 160, subsequent_indent="    ") for c in clauses)
    fig.text(0.01, 0.005, text, fontsize=8, va="bottom", family="monospace")
    fig.tight_layout(rect=(0, 0.02 + 0.016 * (text.count("\n") + 1), 1, 0.97))
    fig.savefig(path, dpi=90)


def draw_rho(ax: Axes, timeline: Timeline, do_nothing: Timeline | None) -> None:
    steps = np.arange(len(timeline.max_rho))
    if do_nothing is not None:
        dn_end = f", game over at step {do_nothing.game_over.step}" if do_nothing.game_over else ""
        dn_steps = np.arange(len(do_nothing.max_rho))
        ax.plot(dn_steps, do_nothing.max_rho, color="0.6", lw=1, ls="--", label=f"do-nothing max rho{dn_end}")
    ax.plot(steps, timeline.max_rho, color="tab:blue", lw=1.4, label="submission max rho")
    ax.axhline(1.0, color="tab:red", lw=0.8, ls=":", label="thermal limit (rho = 1)")
    if timeline.game_over:
        ax.annotate(
            f"game over\nstep {timeline.game_over.step}",
            (timeline.game_over.step, ax.get_ylim()[1]),
            xytext=(-4, -4),
            textcoords="offset points",
            ha="right",
            va="top",
            fontsize=8,
        )
    ax.set_ylabel("max rho")
    ax.legend(loc="upper left", fontsize=8)


def draw_counts(ax: Axes, timeline: Timeline) -> None:
    steps = np.arange(len(timeline.max_rho))
    ax.step(steps, timeline.n_overloaded, where="mid", color="tab:orange", label="overloaded lines (rho >= 1)")
    ax.step(steps, timeline.n_disconnected, where="mid", color="0.4", lw=0.8, label="disconnected lines")
    ax.set_ylabel("lines")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper left", fontsize=8)


def group(spans: list[tuple[int, int, str]]) -> dict[tuple[int, int], list[str]]:
    """Spans that share their first and last step, drawn once with every line named."""
    grouped: dict[tuple[int, int], list[str]] = {}
    for first, last, line in spans:
        grouped.setdefault((first, last), []).append(line)
    return grouped


def draw_events(ax: Axes, timeline: Timeline) -> None:
    """One row per kind of event: the agent's actions by kind, attacks, maintenance, overflow trips."""
    kinds = [k for k in AGENT_KINDS if k != "action" or any(a[1] == "action" for a in timeline.actions)]
    rows = [*kinds, "attack", "maintenance", "overflow trip"]
    y = {row: len(rows) - 1 - i for i, row in enumerate(rows)}
    for kind in kinds:
        colour, marker = AGENT_KINDS[kind]
        x = [step for step, k, _ in timeline.actions if k == kind]
        ax.scatter(x, [y[kind]] * len(x), color=colour, marker=marker, s=22, zorder=3)
    for row, spans, colour in (
        ("attack", timeline.attacks, "tab:red"),
        ("maintenance", timeline.maintenance, "tab:brown"),
    ):
        for (first, last), names in group(spans).items():
            ax.plot([first - 0.4, last + 0.4], [y[row]] * 2, color=colour, lw=5, solid_capstyle="butt")
            ax.annotate(", ".join(names), (first, y[row]), xytext=(0, 5), textcoords="offset points", fontsize=6.5)
    trips = {}
    for step, line in timeline.trips:
        trips.setdefault(step, []).append(line)
    ax.scatter(list(trips), [y["overflow trip"]] * len(trips), color="black", marker="x", s=22, zorder=3)
    for step, names in trips.items():
        if len(names) > 1:
            ax.annotate(
                f"{len(names)} lines",
                (step, y["overflow trip"]),
                xytext=(4, 3),
                textcoords="offset points",
                fontsize=6.5,
            )
    ax.set_yticks(list(y.values()), [f"agent: {r}" if r in AGENT_KINDS else r for r in rows], fontsize=8)
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.grid(axis="y", color="0.9")
