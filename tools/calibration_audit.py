"""Calibration audit: every shipped localization scenario at every agent count (docs/calibration.md).

    PYTHONPATH=src python tools/calibration_audit.py --seed 1 --json audit.json --markdown audit.md

For each built-in scenario of ``massol/data/configs`` whose task scores a belief (the ``landing``
configs ``ch6_*`` run Algorithm 2's databases and have none), ``fly_longmont`` through the fly
engine, and the two scenarios of issue 9's cooperation targets that are not shipped files (noise 3x
the model's + one misleading agent of four; figure 3-3 at p = 0.6 with 50 % message loss), one row
per swept point and agent count: fraction correct, log score beside a uniform belief's, confident
wrong and calibration error, each with its standard error over runs (the calibration error's by the
jackknife over runs).  Sizes (runs x steps) are reduced so the whole audit takes about 15 minutes
of one core; they are in the table.  Nothing is fitted here: it only runs the scenarios as shipped.
The targets (issue 9): confident wrong <= 0.05 and calibration error <= 0.1 in every row; the
``flag`` column names the rows that miss one, and the rows whose log score is worse than uniform.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from massol.app.experiments import builtin_names, load_scenario, run_experiment
from massol.files import write_json, write_text
from massol.sim.scenario import parse_sweep

# name: (runs, steps); None = the config's steps.  Chosen for time, not for any result.
SIZES = {
    "fig3_3": (200, None),
    "fig3_6": (40, None),
    "fig3_7": (40, None),
    "control_1set": (60, None),
    "ch5_synthetic": (60, None),
    "ch5_real_10x10": (20, None),
    "ch5_real_best_10x10": (20, None),
    "ch5_real_landcover_10x10": (20, None),
    "ch5_real_reverse_10x10": (20, None),
    "ch5_real_20x20": (10, None),
    "noise3x_liar": (200, None),
    "fig3_3_loss50": (100, None),
}
FLY = ("fly_longmont", 4, 400, "1,4")  # name, runs, steps, agents

EXTRA = {  # issue 9's cooperation targets that are not shipped files (docs/calibration.md)
    "noise3x_liar": {
        "name": "noise3x_liar", "p": 1.0, "agents": [1, 2, 3, 4], "steps": 100, "runs": 200,
        "world": {"kind": "uniform", "rows": 10, "cols": 10, "sets": 5},
        "motion": {"model": "free"},
        "cooperation": {"broadcast": "sets", "ranging_noise": "bounded", "epsilon": 0.02},
        "truth": {"ranging_noise": "gaussian", "sigma": 0.06, "misleading_agents": 1},
    },
    "fig3_3_loss50": {
        "name": "fig3_3_loss50", "p": 0.6, "agents": [1, 4], "steps": 100, "runs": 100,
        "world": {"kind": "uniform", "rows": 10, "cols": 10, "sets": 5},
        "motion": {"model": "free"},
        "cooperation": {"broadcast": "sets", "ranging_noise": "bounded", "epsilon": 0.02, "drop_rate": 0.5},
    },
}
KEYS = ("fraction_correct", "log_score", "confident_wrong", "calibration_error")
CW_MAX, CE_MAX = 0.05, 0.1


def localization_names() -> list[str]:
    """Built-in simulate scenarios whose task scores a belief, then the extra ones."""
    names = []
    for name in builtin_names():
        if name == FLY[0]:
            continue
        if load_scenario(name).base.task == "localization":
            names.append(name)
    return names + list(EXTRA)


def _sweep(name: str, seed: int, runs: int, steps: int | None):
    overrides = {"runs": runs, "seed": seed}
    if steps is not None:
        overrides["steps"] = steps
    if name in EXTRA:
        raw = dict(EXTRA[name], **overrides)
        return parse_sweep(raw)
    return load_scenario(name, overrides)


def audit_simulate(name: str, seed: int, scale: float, workers: int) -> list[dict]:
    runs, steps = SIZES.get(name, (20, None))
    runs = max(2, int(round(runs * scale)))
    sweep = _sweep(name, seed, runs, steps)
    exp = run_experiment(sweep, workers=workers)
    rows = []
    for r in exp.rows:
        sc = sweep.base
        point = ", ".join(f"{k} = {r[k]}" for k in exp.result.swept if k not in ("agents", "steps"))
        rows.append(_row(name, point, r, sc.rows * sc.cols * sc.headings, exp.elapsed_s, r.get("steps", sc.steps)))
    return rows


def audit_fly(seed: int, scale: float) -> list[dict]:
    from massol.app.fly import fly_config, run_fly

    name, runs, steps, agents = FLY
    cfg = fly_config(name, agents=[int(a) for a in agents.split(",")], runs=max(2, int(round(runs * scale))),
                     steps=steps, seed=seed)
    res, _ = run_fly(cfg)
    states = cfg.rows * cfg.cols * 8
    # a fly row's fraction correct is the tile's (fraction_within_tile); its calibration keys score
    # the tile x heading state, as simulate's do
    return [_row(name, "", dict(r, fraction_correct=r["fraction_within_tile"],
                                 fraction_correct_se=r["fraction_within_tile_se"]),
                 states, res.elapsed_s, cfg.steps) for r in res.rows]


def _row(name: str, point: str, r: dict, states: int, elapsed: float, steps: int) -> dict:
    row = {"scenario": name, "point": point, "agents": r["agents"], "runs": r["runs"], "steps": steps,
           "uniform_log_score": math.log2(states), "elapsed_s": elapsed}
    for k in KEYS:
        row[k], row[k + "_se"] = r.get(k), r.get(k + "_se")
    flags = []
    if row["confident_wrong"] is not None and row["confident_wrong"] > CW_MAX:
        flags.append("cw")
    if row["calibration_error"] is not None and row["calibration_error"] > CE_MAX:
        flags.append("ce")
    if row["log_score"] is not None and row["log_score"] > row["uniform_log_score"]:
        flags.append("worse than uniform")
    row["flag"] = ", ".join(flags)
    reliability = r.get("reliability")
    if reliability is not None:
        row["reliability"] = reliability
    return row


def markdown(rows: list[dict], seed: int, total_s: float) -> str:
    def pm(v, se, fmt):
        if v is None:
            return "—"
        return f"{v:{fmt}} ± {se:{fmt}}" if se is not None else f"{v:{fmt}}"

    out = [f"Seed {seed}; {total_s / 60:.1f} min wall in all.", "",
           "| scenario | point | runs x steps | agents | fraction correct | log score (bits) | uniform | "
           "confident wrong | calibration error | flag |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| `{r['scenario']}` | {r['point']} | {r['runs']} x {r['steps']} | {r['agents']} | "
                   f"{pm(r['fraction_correct'], r['fraction_correct_se'], '.3f')} | "
                   f"{pm(r['log_score'], r['log_score_se'], '.2f')} | {r['uniform_log_score']:.2f} | "
                   f"{pm(r['confident_wrong'], r['confident_wrong_se'], '.4f')} | "
                   f"{pm(r['calibration_error'], r['calibration_error_se'], '.3f')} | {r['flag']} |")
    return "\n".join(out) + "\n"


def plot_reliability(rows: list[dict], out_dir: str, seed: int) -> list[Path]:
    """One reliability diagram per scenario (every row with a ``reliability`` entry) in ``out_dir``."""
    import matplotlib.pyplot as plt

    from massol.files import write_with
    from massol.report.plots import draw_reliability

    written = []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        mine = [dict(r, point_=r["point"]) for r in rows if r["scenario"] == name and r.get("reliability")]
        if mine:
            fig = draw_reliability(mine, ["point_"] if any(r["point"] for r in mine) else [],
                                   title=f"{name}, seed {seed}")
            path = Path(out_dir) / f"reliability_{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            written.append(write_with(path, lambda tmp, fig=fig: fig.savefig(tmp, dpi=110, format="png",
                                                                             bbox_inches="tight"), "plot"))
            plt.close(fig)
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1, help="the scored seed (designs are chosen on seed 0)")
    ap.add_argument("--only", default=None, help="comma-separated scenario names (default: all)")
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every run count (default 1)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--plots", default=None, help="write reliability_<scenario>.png into this folder")
    ap.add_argument("--from-json", default=None, help="only write the table (and plots) of an earlier audit's JSON")
    args = ap.parse_args()
    if args.from_json:
        import json

        done = json.loads(Path(args.from_json).read_text())
        text = markdown(done["rows"], done["seed"], done["elapsed_s"])
        if args.markdown:
            write_text(args.markdown, text)
        if args.plots:
            plot_reliability(done["rows"], args.plots, done["seed"])
        print(text)
        return
    names = localization_names() + [FLY[0]]
    if args.only:
        wanted = args.only.split(",")
        unknown = sorted(set(wanted) - set(names))
        if unknown:
            raise SystemExit(f"unknown scenario(s): {', '.join(unknown)}; known: {', '.join(names)}")
        names = [n for n in names if n in wanted]
    started = time.perf_counter()
    rows = []
    for name in names:
        t0 = time.perf_counter()
        got = audit_fly(args.seed, args.scale) if name == FLY[0] else audit_simulate(name, args.seed, args.scale,
                                                                                      args.workers)
        rows += got
        if args.json:  # after every scenario, so a stopped audit keeps what it measured
            write_json(args.json, {"seed": args.seed, "scale": args.scale,
                                   "elapsed_s": time.perf_counter() - started, "rows": rows})
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
        for r in got:
            print(f"  {r['point']} agents {r['agents']}: " + " ".join(f"{k} {r[k]}" for k in KEYS) + f" {r['flag']}",
                  flush=True)
    total = time.perf_counter() - started
    if args.json:
        write_json(args.json, {"seed": args.seed, "scale": args.scale, "elapsed_s": total, "rows": rows})
    text = markdown(rows, args.seed, total)
    if args.markdown:
        write_text(args.markdown, text)
    if args.plots:
        plot_reliability(rows, args.plots, args.seed)
    print(text)


if __name__ == "__main__":
    main()
