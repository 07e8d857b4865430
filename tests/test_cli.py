"""The command line as other tools call it (SPEC: fixed interfaces)."""

import json
import subprocess
import sys

import pytest

from massol.cli.main import main

REQUIRED = ["agents", "fraction_correct", "distance_error", "heading_error", "steps_to_first_match",
            "entropy_remaining", "map_confidence"]


def test_simulate_writes_the_fixed_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["simulate", "--config", "configs/fig3_3.toml", "--runs", "6", "--steps", "10", "--agents", "1,3",
               "--seed", "2", "--json", str(out), "--plots", str(tmp_path / "plots"), "--quiet"])
    assert rc == 0
    data = json.loads(out.read_text())
    assert data["config"]["runs"] == 6 and data["config"]["agents"] == [1, 3]
    rows = data["results"]
    assert len(rows) == 3 * 2
    for row in rows:
        for key in REQUIRED:
            assert key in row
        assert "p" in row  # swept knobs are carried
    assert {r["agents"] for r in rows} == {1, 3}
    assert (tmp_path / "plots" / "fraction_correct.png").stat().st_size > 1000


def test_simulate_prints_a_table(tmp_path, capsys):
    main(["simulate", "--config", "fig3_3", "--runs", "3", "--steps", "5", "--agents", "2", "--json", str(tmp_path / "x.json")])
    out = capsys.readouterr().out
    assert "fraction_correct" in out and "±" in out


@pytest.mark.parametrize("args,fragment", [
    (["--config", "nope.toml"], "no such scenario file"),
    (["--config", "fig3_3", "--agents", "0,2"], "--agents"),
    (["--config", "fig3_3", "--runs", "0"], "'runs'"),
])
def test_simulate_refuses_bad_options(args, fragment, capsys, tmp_path):
    rc = main(["simulate", *args, "--json", str(tmp_path / "x.json")])
    assert rc == 2
    assert fragment in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_demo_writes_report_plots_and_animation(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "massol.cli", "demo", "--out", str(tmp_path / "demo"), "--runs", "8",
                           "--real-runs", "4", "--quiet"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "demo"
    report = (out / "report.md").read_text()
    assert report.count("|") > 100 and "ch5_real_best_10x10" in report and "Map evaluation" in report
    assert json.loads((out / "fig3_3.json").read_text())["results"]
    assert len(json.loads((out / "ch5_real_10x10.json").read_text())["results"]) == 4
    assert (out / "plots_fig3_3" / "distance_error.png").exists()
    assert (out / "semantic_map.png").stat().st_size > 10000
    assert (out / "beliefs.gif").read_bytes()[:6] == b"GIF89a"
    rows = json.loads((out / "ch6_real_10x10.json").read_text())["results"]
    assert {"agents", "steps", "landing_distance", "landing_distance_floor"} <= set(rows[0])
    assert (out / "landing_map.png").exists()
    page = (out / "report.html").read_text()
    assert page.count('<table class="results">') == 4 and page.count("data:image/gif;base64,") == 1
    assert page.count('class="plot"') >= 4 and "ch5_real_best_10x10" in page


def test_landing_choose_from_an_odometric_database(tmp_path, capsys):
    import numpy as np

    db = np.full((7, 7), np.nan)
    db[3, 3], db[3, 5], db[0, 0] = 0.4, 0.9, 0.95
    np.save(tmp_path / "db.npy", db)
    rc = main(["landing", "choose", "--database", str(tmp_path / "db.npy"), "--position", "4,4", "--altitude", "80",
               "--tile-m", "100", "--json", str(tmp_path / "d.json")])
    assert rc == 0
    d = json.loads((tmp_path / "d.json").read_text())
    assert (d["site"]["row"], d["site"]["col"]) == (3, 5)  # (0, 0) is better but beyond the 240 m glide
    assert "odometric" in capsys.readouterr().out
    assert main(["landing", "choose", "--database", str(tmp_path / "db.npy"), "--position", "4,4", "--altitude", "-3"]) == 2
    assert "altitude" in capsys.readouterr().err
    np.save(tmp_path / "empty.npy", np.full((3, 3), np.nan))
    assert main(["landing", "choose", "--database", str(tmp_path / "empty.npy"), "--position", "1,1", "--altitude", "50"]) == 2
    assert "empty" in capsys.readouterr().err


# --- the engine flag ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("flag,engine", [([], "batched"), (["--engine", "batched"], "batched"),
                                         (["--engine", "online"], "online")])
def test_simulate_passes_the_engine_to_run_sweep(monkeypatch, tmp_path, flag, engine):
    import massol.sim.sweep as sim_sweep

    seen = {}
    real = sim_sweep.run_sweep

    def spy(sweep, progress=None, workers=None, engine="batched"):
        seen["engine"], seen["workers"] = engine, workers
        return real(sweep, progress=progress, workers=workers, engine="batched")

    monkeypatch.setattr(sim_sweep, "run_sweep", spy)
    rc = main(["simulate", "--config", "fig3_3", "--runs", "2", "--steps", "3", "--agents", "1", "--workers", "1",
               *flag, "--json", str(tmp_path / "r.json"), "--quiet"])
    assert rc == 0
    assert seen == {"engine": engine, "workers": 1}
    assert json.loads((tmp_path / "r.json").read_text())["results"]


def test_simulate_refuses_an_unknown_engine(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--config", "fig3_3", "--engine", "warp"])
    assert e.value.code == 2
    assert "--engine" in capsys.readouterr().err


# --- one error path -----------------------------------------------------------------------------------------------

def _err_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def test_a_bad_config_file_is_a_massol_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("runs = 5\nbogus_knob = 3\n")
    rc = main(["simulate", "--config", str(bad), "--json", str(tmp_path / "x.json")])
    assert rc == 2
    lines = _err_lines(capsys)
    assert len(lines) == 1 and lines[0].startswith("massol: error: ") and "bogus_knob" in lines[0]
    assert not (tmp_path / "x.json").exists()


def test_invalid_toml_is_a_massol_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("runs = = 5\n")
    assert main(["simulate", "--config", str(bad)]) == 2
    assert _err_lines(capsys)[0].startswith("massol: error: ")


@pytest.mark.parametrize("argv,fragment", [
    (["simulate", "--config", "fig3_3", "--workers", "0"], "--workers"),
    (["demo", "--runs", "0"], "--runs"),
    (["map", "build", "nope.tif", "--grid", "3by3", "--out", "m.npz"], "--grid"),
    (["map", "show", "nope.npz", "--out", "m.png"], "no such map file"),
    (["landing", "choose", "--altitude", "50"], "give either"),
    (["landing", "choose", "--database", "db.npy", "--altitude", "50"], "--position"),
    (["landing", "choose", "--map", "m.npz", "--altitude", "50"], "--belief"),
    (["landing", "choose", "--database", "nope.npy", "--position", "1,1", "--altitude", "50"], "no such"),
    (["landing", "map", "nope.npz", "--out", "l.png"], "no such map file"),
    (["entropy", "--env", "nope.txt", "--agent-k", "1,1", "--agent-h", "1,2"], "cannot read"),
])
def test_user_errors_are_one_line_and_exit_2(argv, fragment, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    lines = _err_lines(capsys)
    assert len(lines) == 1, lines
    assert lines[0].startswith("massol: error: ") and fragment in lines[0]


def test_every_domain_error_is_a_massol_error():
    from massol.errors import MassolError
    from massol.landing.sites import LandingError
    from massol.sim.scenario import ConfigError
    from massol.world.semantic_map import MapError

    for cls in (ConfigError, MapError, LandingError):
        assert issubclass(cls, MassolError) and issubclass(cls, ValueError)


def _raise(exc):
    def command(args):
        raise exc

    return command


def _patch_command(monkeypatch, name, func):
    import massol.cli.main as cli

    monkeypatch.setattr(cli, name, func)


def test_keyboard_interrupt_exits_130(monkeypatch, capsys):
    _patch_command(monkeypatch, "cmd_entropy", _raise(KeyboardInterrupt()))
    assert main(["entropy", "--env", "x", "--agent-k", "1,1", "--agent-h", "1,2"]) == 130
    assert _err_lines(capsys) == ["massol: interrupted"]


def test_keyboard_interrupt_during_start_up_imports_exits_130(monkeypatch, capsys):
    """Ctrl-C while the console script is still importing numpy and the estimator: one line, exit 130."""
    import importlib.abc
    import sys

    from massol.cli import entry

    class InterruptedImport(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "massol.cli.main":
                raise KeyboardInterrupt
            return None

    monkeypatch.delitem(sys.modules, "massol.cli.main")
    monkeypatch.setattr(sys, "meta_path", [InterruptedImport(), *sys.meta_path])
    assert entry.main(["--version"]) == 130
    assert _err_lines(capsys) == ["massol: interrupted"]


def test_version(capsys):
    import massol

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"massol {massol.__version__}"


def test_the_console_script_imports_nothing_heavy_before_it_can_catch_ctrl_c():
    import subprocess
    import sys

    code = ("import sys, massol.cli.entry; heavy = {'numpy', 'scipy', 'massol.cli.main', 'massol.agent'} & "
            "set(sys.modules); print(sorted(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_an_unexpected_exception_is_an_internal_error_without_traceback(monkeypatch, capsys):
    monkeypatch.delenv("MASSOL_DEBUG", raising=False)
    _patch_command(monkeypatch, "cmd_entropy", _raise(ZeroDivisionError("boom\nsecond line")))
    assert main(["entropy", "--env", "x", "--agent-k", "1,1", "--agent-h", "1,2"]) == 3
    lines = _err_lines(capsys)
    assert len(lines) == 1
    assert lines[0].startswith("massol: internal error: ZeroDivisionError: boom second line")
    assert "please report it" in lines[0] and "Traceback" not in lines[0]


def test_a_bare_value_error_is_internal_not_a_user_error(monkeypatch, capsys):
    monkeypatch.delenv("MASSOL_DEBUG", raising=False)
    _patch_command(monkeypatch, "cmd_entropy", _raise(ValueError("belief or likelihood contains NaN")))
    assert main(["entropy", "--env", "x", "--agent-k", "1,1", "--agent-h", "1,2"]) == 3
    assert _err_lines(capsys)[0].startswith("massol: internal error: ValueError: ")


def test_massol_debug_reraises(monkeypatch):
    monkeypatch.setenv("MASSOL_DEBUG", "1")
    _patch_command(monkeypatch, "cmd_entropy", _raise(ZeroDivisionError("boom")))
    with pytest.raises(ZeroDivisionError):
        main(["entropy", "--env", "x", "--agent-k", "1,1", "--agent-h", "1,2"])


def test_a_missing_optional_dependency_names_the_vision_extra(monkeypatch, capsys):
    _patch_command(monkeypatch, "cmd_map_show", _raise(ModuleNotFoundError("No module named 'cv2'")))
    assert main(["map", "show", "m.npz", "--out", "m.png"]) == 2
    line = _err_lines(capsys)[0]
    assert line.startswith("massol: error: No module named 'cv2'") and ".[vision]" in line


def test_an_unwritable_output_is_a_user_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    rc = main(["simulate", "--config", "fig3_3", "--runs", "1", "--steps", "2", "--agents", "1", "--workers", "1",
               "--quiet", "--json", str(blocker / "sub" / "r.json")])
    assert rc == 2
    assert _err_lines(capsys)[0].startswith("massol: error: ")


def test_camera_options_the_geometry_refuses_are_user_errors(tmp_path, capsys):
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    cv2.imwrite(str(tmp_path / "f.png"), np.full((40, 60, 3), 128, np.uint8))
    assert main(["camera", "project", str(tmp_path / "f.png"), "--out", str(tmp_path / "g.png"), "--altitude", "100",
                 "--fov", "200"]) == 2
    assert "field of view" in _err_lines(capsys)[0]
    assert main(["camera", "project", str(tmp_path / "nope.png"), "--out", str(tmp_path / "g.png"),
                 "--altitude", "100"]) == 2
    assert "not a readable image" in _err_lines(capsys)[0]


# --- the CLI holds no science -------------------------------------------------------------------------------------

def test_the_cli_imports_only_the_app_layer_and_the_errors():
    import ast
    from pathlib import Path

    import massol.cli.main as cli

    tree = ast.parse(Path(cli.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("massol"):
            imported.add(node.module)
        elif isinstance(node, ast.Import):
            imported |= {a.name for a in node.names if a.name.startswith("massol")}
    allowed = {"massol", "massol.errors", "massol.sim.scenario"}  # the package root for __version__; the scenario for ConfigError
    assert {m for m in imported if not m.startswith("massol.app")} <= allowed, imported


def test_task_tables_choose_the_metrics_not_the_result_keys():
    from massol.app.experiments import TASK_TABLES, table_spec
    from massol.core.metrics import TABLE_METRICS
    from massol.sim.scenario import ConfigError

    spec = table_spec("localization").metrics
    assert spec[:len(TABLE_METRICS)] == tuple(TABLE_METRICS)  # the SPEC's keys first, in table order
    assert {"log_score", "confident_wrong", "calibration_error"} <= set(spec)  # calibration beside accuracy
    assert table_spec("landing").by_steps and "landing_distance" in table_spec("landing").metrics
    assert set(TASK_TABLES) >= {"localization", "landing"}
    with pytest.raises(ConfigError, match="no result table"):
        table_spec("juggling")


def test_app_runs_an_experiment_without_the_cli(tmp_path):
    from massol.app.experiments import builtin_sweep, run_experiment

    exp = run_experiment(builtin_sweep("fig3_3", runs=2, steps=3, agents=[1, 2]), workers=1)
    assert exp.table_keys == ("p",)
    assert len(exp.rows) == 3 * 2 and exp.payload["elapsed_s"] >= 0
    table = exp.format_table()
    assert "fraction_correct" in table and "map_confidence" in table
    written = exp.save(tmp_path / "r.json", tmp_path / "plots")
    assert tmp_path / "r.json" in written and (tmp_path / "plots" / "distance_error.png").exists()
    assert set(json.loads((tmp_path / "r.json").read_text())) >= {"config", "results", "swept", "elapsed_s"}


def test_plot_helpers_draw_into_given_axes():
    import numpy as np

    from massol.report import plots

    plt = plots._pyplot()
    fig, (a1, a2) = plt.subplots(1, 2)
    rows = [{"p": 0.8, "agents": k, "fraction_correct": 0.1 * k, "fraction_correct_se": 0.01} for k in (1, 2)]
    assert plots.draw_metric(rows, ["p"], "fraction_correct", ax=a1) is fig
    assert plots.draw_landing_map(np.random.default_rng(0).random((4, 4)), ax=a2) is fig
    assert len(a1.patches) == 2 and a2.images
    plt.close(fig)


def test_a_one_run_row_shows_no_standard_error():
    # one run has no spread: "±0.0000" would claim a certainty the run cannot show
    from massol.report.plots import format_table

    one = {"agents": 1, "runs": 1, "fraction_correct": 0.5, "fraction_correct_se": 0.0}
    many = {"agents": 4, "runs": 8, "fraction_correct": 0.7, "fraction_correct_se": 0.01}
    lines = format_table([one, many], (), metrics=("fraction_correct",)).splitlines()
    assert "±" not in lines[2] and "0.5000" in lines[2]
    assert "0.7000 ±0.0100" in lines[3]
