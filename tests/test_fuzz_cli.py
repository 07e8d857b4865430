"""Fuzzing every command's flags in-process: bad values (NaN, infinity,
negative, zero, huge, malformed, off the grid, folders and wrong extensions
as outputs) end in exit 2 with one ``massol: error:`` line, never a traceback
or exit 3, and leave no temporary file; the known-bad cases of the issue must
be refused, not accepted.  Bounded to well under a minute."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzz_helpers import run_cli

FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
BAD = ["nan", "inf", "-inf", "-1", "0", "1e309", "100000000", "", "abc", "1,2,3", "0,0", "99999,1", "1.5", "-0"]
CATS = ("valley", "hay", "lake")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from massol.world.semantic_map import SemanticMap

    d = tmp_path_factory.mktemp("fuzzcli")
    rng = np.random.default_rng(0)
    m = SemanticMap(probs=rng.dirichlet(np.ones(3), size=(4, 4)), categories=CATS, classifier="test",
                    tile_size_m=50.0)
    m.save(d / "m.npz")
    np.save(d / "belief.npy", np.full((4, 4), 1 / 16))
    np.save(d / "db.npy", np.where(rng.random((4, 4)) < 0.5, np.nan, rng.random((4, 4))))
    (d / "env.txt").write_text("a b a\nb c a\nc a b\n")
    import cv2

    cv2.imwrite(str(d / "frame.png"), rng.integers(0, 255, (40, 60, 3), dtype=np.uint8))
    (d / "binary.toml").write_bytes(b"\x00\xff[[]]==")
    (d / "empty.toml").write_text("")
    (d / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    return d


@pytest.fixture(autouse=True)
def _in_the_fixture_folder(files, monkeypatch):
    """Relative paths drawn as flag values (``--plots -1``) land in the test's folder, not the checkout."""
    monkeypatch.chdir(files)


def commands(d):
    """Each command with its good arguments and the flags to corrupt."""
    return {
        "entropy": (["entropy", "--env", f"{d}/env.txt", "--agent-k", "1,1", "--agent-h", "2,2", "--points", "5"],
                    ["--agent-k", "--agent-h", "--points", "--env", "--json", "--plot"]),
        "landing map": (["landing", "map", f"{d}/m.npz", "--out", f"{d}/out/l.png", "--weights", "imagenet1k"],
                        ["--out", "--top", "--weights", "--json", "--finer"]),
        "landing choose": (["landing", "choose", "--database", f"{d}/db.npy", "--position", "2,2", "--altitude", "300"],
                           ["--position", "--altitude", "--sink-rate", "--glide-ratio", "--tile-m", "--database"]),
        "map show": (["map", "show", f"{d}/m.npz", "--out", f"{d}/out/s.png"], ["--out", "--top"]),
        "camera project": (["camera", "project", f"{d}/frame.png", "--out", f"{d}/out/g.png", "--altitude", "100",
                            "--size", "32"],
                           ["--out", "--altitude", "--fov", "--roll", "--pitch", "--yaw", "--size", "--mpp"]),
        "simulate": (["simulate", "--config", "fig3_3", "--runs", "2", "--steps", "3", "--agents", "1", "--quiet"],
                     ["--runs", "--steps", "--agents", "--seed", "--workers", "--config", "--json", "--plots"]),
        "map build": (["map", "build", f"{d}/frame.png", "--grid", "2x2", "--out", f"{d}/out/b.npz", "--bands", "1,2,3"],
                      ["--grid", "--out", "--bands", "--like"]),
    }


def corrupt(argv: list[str], flag: str, value: str) -> list[str]:
    argv = list(argv)
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]
    return argv


@FUZZ
@given(command=st.sampled_from(["entropy", "landing map", "landing choose", "map show", "camera project", "simulate",
                                "map build"]),
       data=st.data())
def test_every_flag_with_bad_values(files, command, data):
    good, flags = commands(files)[command]
    argv = list(good)
    for flag in data.draw(st.lists(st.sampled_from(flags), min_size=1, max_size=2, unique=True)):
        value = data.draw(st.sampled_from(BAD + [str(files), str(files / "nope.npz"), str(files / "x.xyz")]))
        argv = corrupt(argv, flag, value)
    if command == "map build" and "--grid" not in argv[5:] and all(v not in BAD for v in argv):
        argv = corrupt(argv, "--grid", "0x0")  # never run the classifier in the fuzz loop
    if command == "map build":
        argv = corrupt(argv, "--onnx", str(files / "nope.onnx"))  # refused before any model loads
    run_cli(argv, "cli flags", files)


KNOWN_BAD = [  # each was accepted or crashed before (issue 11)
    ["entropy", "--env", "{d}/env.txt", "--agent-k", "1,1", "--agent-h", "2,2", "--points", "100000000"],
    ["entropy", "--env", "{d}/env.txt", "--agent-k", "1,1", "--agent-h", "2,2", "--points", "0"],
    ["entropy", "--env", "{d}/env.txt", "--agent-k", "9,9", "--agent-h", "2,2"],
    ["landing", "map", "{d}/m.npz", "--out", "{d}", "--top", "2"],
    ["landing", "map", "{d}/m.npz", "--out", "{d}/kb/dir", "--top", "2"],
    ["landing", "map", "{d}/m.npz", "--out", "{d}/kb/x.png", "--top", "-1"],
    ["landing", "choose", "--database", "{d}/db.npy", "--position", "9,9", "--altitude", "300"],
    ["landing", "choose", "--database", "{d}/db.npy", "--position", "1,1", "--altitude", "nan"],
    ["landing", "choose", "--database", "{d}/db.npy", "--position", "1,1", "--altitude", "300", "--tile-m", "inf"],
    ["map", "show", "{d}/m.npz", "--out", "{d}/kb/s.png", "--top", "0"],
    ["map", "show", "{d}/m.npz", "--out", "{d}/kb/s.png", "--top", "99"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}/kb/g.png", "--altitude", "100", "--size", "0"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}/kb/g.png", "--altitude", "100", "--size", "100000"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}/kb/g.png", "--altitude", "100", "--mpp", "0"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}/kb/g.png", "--altitude", "nan"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}/kb/g.png", "--altitude", "100", "--roll", "nan"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}/kb/g.xyz", "--altitude", "100"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}", "--altitude", "100"],
    ["camera", "project", "{d}/frame.png", "--out", "{d}/env.txt/g.png", "--altitude", "100"],
    ["map", "build", "{d}/frame.png", "--grid", "2x2", "--out", "{d}/kb/b.npz", "--bands", "5,3,2,1"],
    ["map", "build", "{d}/frame.png", "--grid", "100000x2", "--out", "{d}/kb/b.npz"],
    ["map", "build", "{d}/frame.png", "--grid", "2x2", "--out", "{d}/kb/b.png"],
    ["simulate", "--config", "fig3_3", "--runs", "100000000", "--quiet"],
    ["simulate", "--config", "fig3_3", "--agents", "1,5000", "--quiet"],
    ["simulate", "--config", "fig3_3", "--workers", "0", "--quiet"],
    ["simulate", "--config", "fig3_3", "--runs", "2", "--json", "{d}", "--quiet"],
    # a second generated set (session 3): each crashed, was accepted or left a file behind before
    ["landing", "map", "{d}/m.npz", "--out", "{d}/kb/f.png", "--finer", "{d}/nope.npz"],
    ["landing", "map", "{d}/m.npz", "--out", "{d}/kb/f.png", "--finer", "{d}/env.txt"],
    ["simulate", "--config", "{d}/binary.toml", "--quiet"],
    ["simulate", "--config", "{d}/empty.toml", "--quiet"],
    ["report", "{d}/deep.json", "--html", "{d}/kb/r.html"],
    ["fly", "--config", "fly_longmont", "--steps", "1000000000", "--quiet", "--json", "{d}/kb/f.json"],
    ["fly", "--config", "fly_longmont", "--runs", "100000000", "--quiet", "--json", "{d}/kb/f.json"],
    ["fly", "--config", "fly_longmont", "--steps", "2", "--quiet", "--json", "{d}/kb/f.json", "--gif", "{d}/kb/f.png"],
    ["fly", "--config", "fly_longmont", "--steps", "2", "--quiet", "--json", "{d}/kb/f.json", "--geojson", "{d}/kb/f.txt"],
    ["fly", "--config", "fly_longmont", "--steps", "2", "--quiet", "--json", "{d}/kb/f.json", "--plot", "{d}/kb/f.gif"],
    ["fly", "--config", "{d}/binary.toml", "--quiet", "--json", "{d}/kb/f.json"],
    ["fly", "--config", "{d}/empty.toml", "--quiet", "--json", "{d}/kb/f.json"],
    # guidance in fly and swarm (issue 13)
    ["fly", "--config", "fly_longmont", "--guidance", "landing", "--steps", "2", "--quiet", "--json", "{d}/kb/f.json"],
    ["fly", "--config", "fly_longmont", "--guidance", "", "--steps", "2", "--quiet", "--json", "{d}/kb/f.json"],
    ["fly", "--config", "fly_longmont", "--guidance", "Information", "--quiet", "--json", "{d}/kb/f.json"],
    ["swarm", "--config", "ch5_synthetic", "--agents", "2", "--guidance", "greedy", "--quiet", "--json", "{d}/kb/s.json"],
    ["swarm", "--config", "ch5_synthetic", "--agents", "2", "--guidance", "", "--quiet", "--json", "{d}/kb/s.json"],
    ["simulate", "--config", "fig3_3", "--guidance", "nan", "--quiet", "--json", "{d}/kb/x.json"],
]


@pytest.mark.parametrize("argv", KNOWN_BAD, ids=lambda a: " ".join(a[:2] + a[-2:]))
def test_known_bad_inputs_are_refused(files, argv):
    argv = [a.format(d=files) for a in argv]
    run_cli(argv, "cli known bad", files, must_refuse=True)
    written = [p for p in (files / "kb").rglob("*") if p.is_file()] if (files / "kb").exists() else []
    assert not written, written  # a refused command writes nothing


def test_good_commands_still_write_their_files(files):
    for command in ("entropy", "landing map", "landing choose", "map show", "camera project"):
        good, _ = commands(files)[command]
        rc, out, err = run_cli(list(good), "cli good", files)
        assert rc == 0, (command, err)
    assert (files / "out" / "l.png").stat().st_size > 0 and (files / "out" / "g.png").stat().st_size > 0
