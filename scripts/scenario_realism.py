"""Generated weeks against the bundled ones, per grid: the realism table and plot of docs/scenarios.md (issue 24).

    .venv/bin/python scripts/scenario_realism.py --grid l2rpn_neurips_2020_track1 \\
        --generated data/weeks/l2rpn_neurips_2020_track1_validation --plot docs/scenarios_track1.png \\
        --json runs/realism_track1.json [--scores runs/eval_track1.json]

For the bundled env's weeks and for every week of the generated folder: the total load by hour of day (mean and
peak), the renewable share of the energy produced, the redispatchable units' ramp use (the mean of |dP| over the
unit's max ramp, and the share of steps at >= 90 % of it), and how long do-nothing lasts. ``--scores`` takes
scripts/evaluate_weeks.sh's JSON files of the generated folder: the generated weeks are then those scored, with the
agent's score and do-nothing's steps from them; without it, and for the bundled weeks, do-nothing is played here
(LightSimBackend, env seeds 0-4, the mean). The load, renewable and ramp figures read the chronics files.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from training.generate_cases import bundled_folder, grid_of  # noqa: E402

RENEWABLE = ("wind", "solar")


def read_week(week: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(load_p, prod_p) of one chronics folder, indexed by time."""
    start = pd.to_datetime((week / "start_datetime.info").read_text().strip())
    step = pd.to_timedelta((week / "time_interval.info").read_text().strip() + ":00")
    load = pd.read_csv(week / "load_p.csv.bz2", sep=";")
    prod = pd.read_csv(week / "prod_p.csv.bz2", sep=";")
    index = pd.DatetimeIndex([start + i * step for i in range(len(load))])
    return load.set_index(index), prod.set_index(index)


def week_figures(week: Path, units: pd.DataFrame) -> dict:
    """The data figures of one week (no simulation)."""
    load, prod = read_week(week)
    total = load.sum(axis=1)
    kind = units.set_index("name").loc[prod.columns, "type"]
    renewable = prod.loc[:, kind.isin(RENEWABLE).to_numpy()].sum().sum() / prod.sum().sum()
    ramp = units.set_index("name").loc[prod.columns, "max_ramp_up"].astype(float)
    redisp = ramp[ramp > 0].index
    use = prod[redisp].diff().abs().iloc[1:] / ramp[redisp]
    hourly = total.groupby(total.index.hour)
    return {"week": week.name, "start": str(load.index[0]), "steps": len(load) - 1,
            "load_mean": float(total.mean()), "load_peak": float(total.max()),
            "hour_mean": hourly.mean().round(1).tolist(), "hour_peak": hourly.max().round(1).tolist(),
            "renewable_share": float(renewable), "ramp_use": float(use.to_numpy().mean()),
            "ramp_at_90": float((use.to_numpy() >= 0.9).mean())}  # fmt: skip


def do_nothing_steps(env_folder: Path, names: list[str], seeds: range) -> dict[str, float]:
    """Mean steps do-nothing lasts on each named chronics folder of ``env_folder`` over env ``seeds`` (the seed
    draws track 1's line attacks)."""
    from training.scenarios import make_env

    steps: dict[str, list[int]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make_env(str(env_folder))
        for path in (p for p in env.chronics_handler.available_chronics() if Path(p).name in names):
            for seed in seeds:
                env.set_id(path)
                env.seed(seed)
                env.reset()
                done, n = False, 0
                while not done:
                    _, _, done, _ = env.step(env.action_space())
                    n += 1
                steps.setdefault(Path(path).name, []).append(n)
        env.close()
    return {name: float(np.mean(v)) for name, v in steps.items()}


def figures(env_folder: Path, chronics: Path, episodes: dict[str, dict] | None = None) -> list[dict]:
    """Every week's figures; do-nothing from ``episodes`` (evaluate.py's records, by week) where given, else
    played here on env seeds 0-4."""
    units = pd.read_csv(env_folder / "prods_charac.csv")
    weeks = sorted(p for p in chronics.iterdir() if (p / "load_p.csv.bz2").is_file())
    rows = [week_figures(w, units) for w in weeks]
    if episodes is None:
        survived = do_nothing_steps(env_folder, [w.name for w in weeks], range(5))
    else:
        survived = {name: e["do_nothing_steps"] for name, e in episodes.items()}
    for row in rows:
        row["do_nothing_steps"] = survived.get(row["week"])  # None: a week not scored
    return rows


def summarize(rows: list[dict], scores: dict[str, float] | None = None) -> dict:
    out = {"weeks": len(rows), "steps": int(np.mean([r["steps"] for r in rows]))}
    for key in ("load_mean", "load_peak", "renewable_share", "ramp_use", "ramp_at_90"):
        values = np.array([r[key] for r in rows])
        out[key] = [float(values.mean()), float(values.min()), float(values.max())]
    out["hour_mean"] = np.mean([r["hour_mean"] for r in rows], axis=0).round(1).tolist()
    out["hour_peak"] = np.max([r["hour_peak"] for r in rows], axis=0).round(1).tolist()
    played = [r for r in rows if r["do_nothing_steps"] is not None]
    out["do_nothing_weeks"] = len(played)
    out["do_nothing_survival"] = float(np.mean([r["do_nothing_steps"] / r["steps"] for r in played] or [np.nan]))
    out["do_nothing_complete"] = float(np.mean([r["do_nothing_steps"] >= r["steps"] for r in played] or [np.nan]))
    if scores:
        out["agent_score"] = float(np.mean(list(scores.values())))
        out["agent_weeks"] = len(scores)
    return out


def plot(grid: str, bundled: list[dict], generated: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    hours = np.arange(24)
    gen_mean = np.array([r["hour_mean"] for r in generated])
    axes[0].fill_between(hours, gen_mean.min(axis=0), gen_mean.max(axis=0), alpha=0.25, label="generated: range")
    axes[0].plot(hours, gen_mean.mean(axis=0), label=f"generated: mean of {len(generated)} weeks")
    axes[0].plot(hours, np.max([r["hour_peak"] for r in generated], axis=0), "C0:", label="generated: peak")
    for r in bundled:
        axes[0].plot(hours, r["hour_mean"], "k--", lw=1, label=f"bundled {r['week']}: mean")
    axes[0].plot(hours, np.max([r["hour_peak"] for r in bundled], axis=0), "k:", lw=1, label="bundled: peak")
    axes[0].set(xlabel="hour of day", ylabel="total load, MW", title="load by hour of day (mean over a week, peak)")
    axes[0].legend(fontsize=7)
    month = [pd.Timestamp(r["start"]).dayofyear for r in generated]
    for ax, key, label in ((axes[1], "renewable_share", "renewable share of energy"),
                           (axes[2], "ramp_use", "mean |dP| / max ramp, redispatchable units")):  # fmt: skip
        ax.scatter(month, [r[key] for r in generated], label="generated")
        ax.scatter([pd.Timestamp(r["start"]).dayofyear for r in bundled], [r[key] for r in bundled], marker="x",
                   c="k", s=60, label="bundled")  # fmt: skip
        ax.set(xlabel="day of year of the week's start", title=label)
        ax.legend(fontsize=7)
    fig.suptitle(grid)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--grid", required=True, help="the grid (training.generate's --env)")
    parser.add_argument("--generated", type=Path, required=True, help="a training.generate env folder")
    parser.add_argument(
        "--scores",
        type=Path,
        nargs="+",
        help="evaluate.py --json files of --generated's weeks\n"
        "(scripts/evaluate_weeks.sh writes one a week): the agent's score, on the weeks they cover",
    )
    parser.add_argument("--plot", type=Path, help="write the figure here (png)")
    parser.add_argument("--json", type=Path, help="write every week's figures and the summaries here")
    args = parser.parse_args(argv)
    grid = grid_of(args.grid)
    bundled_env = bundled_folder(grid.dataset, grid.mix)
    bundled = figures(bundled_env, bundled_env / "chronics")
    episodes = None
    if args.scores:
        episodes = {e["scenario"]: e for path in args.scores for e in json.loads(path.read_text())["episodes"]}
    generated = figures(args.generated, args.generated / "chronics", episodes)
    scores = episodes and {name: e["score"] for name, e in episodes.items()}
    months = {pd.Timestamp(r["start"]).month for r in bundled}
    same = [r for r in generated if pd.Timestamp(r["start"]).month in months]
    report = {"grid": grid.name, "bundled": summarize(bundled), "generated": summarize(generated, scores),
              "weeks": {"bundled": bundled, "generated": generated}}  # fmt: skip
    if same:  # the load follows the season: the like-for-like comparison is on the bundled weeks' months
        same_scores = scores and {r["week"]: scores[r["week"]] for r in same if r["week"] in scores}
        report[f"generated, months {sorted(months)}"] = summarize(same, same_scores)
    if args.plot:
        plot(grid.name, bundled, generated, args.plot)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    print(table(report))
    return 0


def spread(summary: dict, key: str, scale: float = 1.0, fmt: str = ".0f") -> str:
    """``mean (min-max)`` of one summarized figure."""
    mean, low, high = (v * scale for v in summary[key])
    return f"{mean:{fmt}} ({low:{fmt}}-{high:{fmt}})"


def table(report: dict) -> str:
    """The realism table of one grid, in markdown."""
    head = "| source | weeks | steps | load mean MW | load peak MW | renewable share | ramp use | steps >= 90 % ramp |"
    lines = [head + " do-nothing survival | do-nothing complete | agent score |", "|" + "---|" * 11]
    for source in [k for k in report if k.startswith(("bundled", "generated"))]:
        s = report[source]
        score = f"{s['agent_score']:.2f} ({s['agent_weeks']} weeks)" if "agent_score" in s else "-"
        survival, complete = "-", "-"
        if s["do_nothing_weeks"]:
            survival = f"{100 * s['do_nothing_survival']:.1f} %"
            complete = f"{100 * s['do_nothing_complete']:.0f} % of {s['do_nothing_weeks']}"
        lines.append(f"| {source} | {s['weeks']} | {s['steps']} | {spread(s, 'load_mean')} | {spread(s, 'load_peak')} "
                     f"| {spread(s, 'renewable_share', 100, '.1f')} % | {spread(s, 'ramp_use', 100, '.1f')} % | "
                     f"{spread(s, 'ramp_at_90', 100, '.2f')} % | {survival} | "
                     f"{complete} | {score} |")  # fmt: skip
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
