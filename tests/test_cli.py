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
