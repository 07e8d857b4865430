"""``massol demo``: the main job on the embedded default data, end to end.

Build a semantic map of real satellite imagery (Longmont, CO), judge it,
localize 1-4 agents on it (chapter 5) with the dissertation's sensor and the
best one, run the chapter-6 landing experiment, animate four agents' beliefs,
and finish with a small figure 3-3 on synthetic set worlds.  Everything goes
into one folder: ``report.md``, ``report.html`` (one self-contained page), ``semantic_map.png``, ``map_evaluation.json``,
``landing_map.png``, ``beliefs.gif``, one ``NAME.json`` and ``plots_NAME/``
per experiment.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from massol.app.experiments import Experiment, builtin_sweep, run_experiment
from massol.app.maps import DEMO_EVALUATION_METRICS, format_evaluation, format_selection
from massol.files import write_json, write_text

DEMO_EVALUATION_ROWS = 12
REAL_EXPERIMENTS = ("ch5_real_10x10", "ch5_real_best_10x10")
LANDING_EXPERIMENT = "ch6_real_10x10"


@dataclass(frozen=True)
class DemoResult:
    """Where the demo wrote its outputs, and the experiments it ran (by output name)."""

    out_dir: Path
    report: Path
    experiments: dict[str, Experiment] = field(default_factory=dict)
    files: tuple[Path, ...] = ()


def run_demo(out_dir: str | Path = "massol-demo", runs: int = 200, real_runs: int = 100, quiet: bool = False,
             say: Callable[..., None] = print, workers: int | None = None) -> DemoResult:
    """Run the demo into ``out_dir``: ``runs`` Monte Carlo runs per point of the
    synthetic figure 3-3 part, ``real_runs`` per point of the real-imagery part.
    ``say`` receives the progress lines and tables (nothing when ``quiet``)."""
    from massol.landing.sites import goodness, load_weights
    from massol.report.plots import belief_animation, plot_landing_map, plot_semantic_map
    from massol.sim.harness import trace
    from massol.vision.datasets import longmont_maps, longmont_pair
    from massol.vision.mapping import evaluate_queries

    if quiet:
        say = _silent
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    experiments: dict[str, Experiment] = {}

    def experiment(name: str, sweep, title: str) -> Experiment:
        exp = run_experiment(sweep, title=title, workers=workers, quiet=quiet)
        files.extend(exp.save(out / f"{name}.json", out / f"plots_{name}"))
        say(exp.headline())
        say(exp.format_table())
        experiments[name] = exp
        return exp

    lines = ["# massol demo\n"]
    say("1/6 semantic maps of Longmont, CO (WorldView-3 map, WorldView-2 flight views), EfficientNet-Lite0 ...")
    world_map, queries = longmont_maps(10, 10)
    files.append(plot_semantic_map(world_map, out / "semantic_map.png"))

    say("2/6 judging the map: descriptor x distance x likelihood x matching ...")
    rows = evaluate_queries(world_map, queries[0])
    write_json(out / "map_evaluation.json", rows)
    files.append(out / "map_evaluation.json")
    # the whole grid of sensors is 100+ rows: the report shows the held-out selection and the best few
    shown = sorted((r for r in rows if r.get("temperature") == "held-out"), key=lambda r: r["tile_log_score"])
    dissertation = [r for r in rows if (r["descriptor"], r["distance"], r["likelihood"], r["matching"])
                    == ("probs", "euclidean", "inverse", "north-up") and r.get("temperature") == "held-out"]
    shown = (shown[:DEMO_EVALUATION_ROWS] or rows[:DEMO_EVALUATION_ROWS]) + dissertation
    lines += ["## Map evaluation (WorldView-2 multispectral queries against the WorldView-3 map, 10x10)\n",
              "Sensor selection on held-out tiles (each half of the map chooses, the other half scores):\n",
              *(f"* {line}" for line in format_selection(rows).splitlines()), "",
              f"The {len(shown) - len(dissertation)} best of {len(rows)} rows by the tile log score (bits; temperatures "
              "fitted on the other half), then the dissertation's sensor (probabilities, Euclidean, eq. 5.2); every "
              "row is in `map_evaluation.json`:\n",
              format_evaluation(shown, DEMO_EVALUATION_METRICS, markdown=True), ""]

    for name in REAL_EXPERIMENTS:
        say(f"3/6 chapter-5 experiment {name} ({real_runs} runs x 400 steps x 1-4 agents) ...")
        exp = experiment(name, builtin_sweep(name, runs=real_runs), name)
        lines += [f"## {name}: {real_runs} runs x {exp.sweep.base.steps} steps\n",
                  exp.sweep.base.description.replace("\n", " ") + "\n", exp.format_table(markdown=True), ""]

    say("4/6 chapter-6 landing experiment (Algorithm 2) and the landing map ...")
    weights, _, _ = load_weights("imagenet1k").vector(world_map.categories)
    files.append(plot_landing_map(goodness(world_map.probs, weights), out / "landing_map.png",
                                  title="landing goodness of the WorldView-3 map (10x10)"))
    exp = experiment(LANDING_EXPERIMENT, builtin_sweep(LANDING_EXPERIMENT, runs=real_runs), LANDING_EXPERIMENT)
    lines += [f"## {LANDING_EXPERIMENT}: landing scores shared by Algorithm 2, {real_runs} runs\n",
              exp.sweep.base.description.replace("\n", " ") + "\n", exp.format_table(markdown=True), ""]

    say("4/6 land-cover map of Longmont (terrain classes from true colour) and its landing map ...")
    from massol.vision.landcover import LandcoverClassifier

    lc_map, _ = longmont_maps(10, 10, classifier=LandcoverClassifier())
    sat_rgb = longmont_pair().satellite.rgb
    files.append(plot_semantic_map(lc_map, out / "landcover_map.png", background=sat_rgb))
    lc_w, _, _ = load_weights("landcover").vector(lc_map.categories)
    files.append(plot_landing_map(goodness(lc_map.probs, lc_w), out / "landcover_landing_map.png", background=sat_rgb,
                                  title="landing goodness, land-cover classes (10x10)"))
    lines += ["## Land cover (docs/terrain.md)\n", "`landcover_map.png`: each tile's most probable terrain class over the "
              "WorldView-3 image; `landcover_landing_map.png`: its landing goodness (table `landcover`).\n"]

    say("5/6 animation of four agents' beliefs ...")
    sc = replace(builtin_sweep("ch5_real_10x10").base, agents=4, steps=120)
    files.append(belief_animation(trace(sc), out / "beliefs.gif", background=longmont_pair().satellite.rgb, every=3,
                                  title="ch5_real_10x10, 4 agents"))

    lines += _fly_step(out, files, say)

    say(f"6/6 figure 3-3 on synthetic set worlds ({runs} runs) ...")
    exp = experiment("fig3_3", builtin_sweep("fig3_3", runs=runs, name="figure 3-3 (small)"), "figure 3-3 demo")
    lines += [f"## Figure 3-3 on synthetic set worlds: {runs} runs x {exp.sweep.base.steps} steps\n",
              exp.format_table(markdown=True), ""]

    report = out / "report.md"
    write_text(report, "\n".join(lines))
    files.append(report)
    from massol.app.reports import write_html_report

    say("writing report.html (tables, plots, configs and the animation on one page) ...")
    files.append(write_html_report([out / f"{name}.json" for name in experiments], out / "report.html",
                                   gifs=[out / "beliefs.gif"], title="massol demo"))
    return DemoResult(out, report, experiments, tuple(files))


FLY_STEPS = 60


def _fly_step(out: Path, files: list, say) -> list[str]:
    """A short fly_longmont (1 run, 1 and 4 agents): its table, GIF and error plot for the report."""
    from massol.app.fly import fly_config, format_fly_table, run_fly

    say(f"5b/6 fly_longmont: 4 parafoils over WorldView-2 imagery, {FLY_STEPS} frames each, classified as they come ...")
    cfg = fly_config("fly_longmont", runs=1, steps=FLY_STEPS)
    res, written = run_fly(cfg, json_out=out / "fly_longmont.json", gif=out / "flight.gif",
                           plot=out / "fly_error_m.png")
    files.extend(written)
    table = format_fly_table(res, markdown=True)
    say(table)
    return [f"## fly_longmont: 1 run x {FLY_STEPS} steps of 1 s, a fresh camera frame every step "
            f"({res.elapsed_s:.0f} s)\n", "Errors in metres (MAP tile centre to the true position); "
            "`flight.gif` shows each parafoil's frame beside its belief; docs/fly.md has the 8-run table.\n",
            table, ""]


def _silent(*_args, **_kwargs) -> None:
    pass
