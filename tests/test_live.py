"""Live agents: the wire format (fuzzed), the radio, one agent's datagram handling, and whole swarms on the loopback."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from massol.agent.agent import Agent
from massol.app.experiments import builtin_names, load_scenario
from massol.cli.main import main
from massol.live import wire
from massol.live.agent_process import LiveAgent
from massol.live.common import LiveWorld
from massol.live.radio import Attacks, Radio, RadioConfig, RadioError
from massol.sensors.base import SetObservation, ViewObservation
from massol.sim.flight import Flight
from massol.sim.localization import _one_agent
from massol.sim.scenario import ConfigError, parse_sweep

KEY = bytes(range(32))
ROOT = Path(__file__).resolve().parents[1]
CH5 = ROOT / "configs" / "ch5_synthetic.toml"


# --- wire format ---------------------------------------------------------------------------------------------------

frames = st.tuples(st.sampled_from(sorted(wire.TYPES)), st.integers(0, 255), st.integers(0, 2 ** 32 - 1),
                   st.integers(0, 2 ** 32 - 1), st.binary(max_size=80))


@given(frames)
def test_a_frame_survives_encode_and_decode(f):
    kind, sender, seq, step, payload = f
    data = wire.encode_frame(KEY, kind, sender, seq, step, payload)
    assert len(data) == wire.MIN_FRAME + len(payload)
    assert wire.parse_frame(KEY, data) == wire.Frame(kind, sender, seq, step, payload)


@given(frames, st.data())
def test_any_changed_bit_or_another_key_is_rejected(f, data):
    frame = wire.encode_frame(KEY, *f)
    i = data.draw(st.integers(0, len(frame) - 1))
    bit = data.draw(st.integers(0, 7))
    flipped = bytearray(frame)
    flipped[i] ^= 1 << bit
    with pytest.raises(wire.WireError) as e:
        wire.parse_frame(KEY, bytes(flipped))
    assert e.value.reason in ("version", "type", "tag")
    with pytest.raises(wire.WireError, match="tag"):
        wire.parse_frame(b"another key of 16+ bytes", frame)


@settings(max_examples=400)
@given(st.binary(max_size=200))
def test_the_parser_takes_any_datagram_without_a_traceback(data):
    """Every datagram either is an authentic frame or raises WireError with a known reason; a
    verifier's windows change only for accepted frames."""
    v = wire.Verifier(KEY, range(4), wire.BROADCAST_TYPES)
    before = [(w.top, w.bits) for w in v.windows.values()]
    try:
        wire.unwrap(data)
        v.check(data)
    except wire.WireError as e:
        assert e.reason in wire.REASONS
        assert [(w.top, w.bits) for w in v.windows.values()] == before
    for decode in (lambda b: wire.decode_observation(b, 5, 100), lambda b: wire.decode_set_probs(b, 5),
                   lambda b: wire.decode_step(b, 5, 100, 6), lambda b: wire.decode_report(b, 4)):
        try:
            decode(data)
        except wire.WireError as e:
            assert e.reason == "payload"


def test_a_forged_future_sequence_number_does_not_block_the_genuine_stream():
    """The MAVLink-signing failure: a window moved before the tag is checked rejects what follows."""
    v = wire.Verifier(KEY, [0], wire.BROADCAST_TYPES)
    genuine = wire.encode_frame(KEY, wire.RAW, 0, 5, 0, b"\x00\x11")
    forged = bytearray(wire.encode_frame(KEY, wire.RAW, 0, 10 ** 9, 0, b"\x00\x11"))
    forged[-1] ^= 0xFF
    with pytest.raises(wire.WireError, match="tag"):
        v.check(bytes(forged))
    frame, _ = v.check(genuine)
    assert frame.seq == 5
    with pytest.raises(wire.WireError) as e:
        v.check(genuine)  # the same frame again: a replay
    assert e.value.reason == "replay"


def test_the_replay_window_takes_reordered_frames_once_and_refuses_old_ones():
    w = wire.ReplayWindow()
    taken = []
    for seq in [10, 8, 12, 9, 8, 12, 11, 10, 100, 37, 36, 99]:
        if w.fresh(seq):
            w.commit(seq)
            taken.append(seq)
    # 36 is exactly 64 below 100 (outside the window), 37 is the oldest still inside it.
    assert taken == [10, 8, 12, 9, 11, 100, 37, 99]


def test_a_validation_failure_leaves_the_window_unchanged():
    v = wire.Verifier(KEY, [1], wire.BROADCAST_TYPES)
    frame = wire.encode_frame(KEY, wire.SETS, 1, 3, 7, b"")

    def stale(f):
        raise wire.WireError("stale", "test")

    with pytest.raises(wire.WireError, match="stale"):
        v.check(frame, stale)
    assert v.check(frame)[0].seq == 3  # still fresh


@given(st.integers(0, 3), st.integers(1, 254), st.data())
def test_set_observations_survive_the_wire(depth, sets, data):
    n = 1 + 3 * depth
    labels = np.array(data.draw(st.lists(st.integers(-1, sets - 1), min_size=n, max_size=n)))
    payload = wire.encode_observation(SetObservation(labels, depth), sets)
    assert len(payload) == 1 + ((n + 1) // 2 if sets <= 15 else n)
    back = wire.decode_observation(payload, sets)
    assert back.depth == depth and back.labels.tolist() == labels.tolist()


@given(st.integers(0, 3), st.sampled_from([2 ** 16, 2 ** 32]), st.booleans(), st.data())
def test_view_observations_survive_the_wire(depth, views, with_counts, data):
    n = 1 + 3 * depth
    view = np.array(data.draw(st.lists(st.integers(0, views - 1), min_size=n, max_size=n)))
    seen = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    counts = np.array(data.draw(st.lists(st.integers(0, 1000), min_size=n, max_size=n))) if with_counts else None
    payload = wire.encode_observation(ViewObservation(view, seen, depth), views=views, counts=counts)
    assert len(payload) == 3 + n * (2 if views <= 2 ** 16 else 4) + (n if with_counts else 0)
    back, back_counts = wire.decode_observation(payload, views=views, with_counts=True)
    assert back.seen.tolist() == seen.tolist()
    assert back.view[seen].tolist() == view[seen].tolist()
    if with_counts:
        assert back_counts.tolist() == np.minimum(counts, 255).tolist()
    else:
        assert back_counts is None


@given(st.lists(st.floats(0, 1), min_size=1, max_size=20).filter(lambda p: sum(p) > 0.01))
def test_set_probabilities_are_quantized_to_u16(p):
    p = np.array(p) / np.sum(p)
    q = wire.decode_set_probs(wire.encode_set_probs(p), len(p))
    assert q.sum() == pytest.approx(1.0)
    assert np.abs(q - p).max() <= 2.0 * len(p) / 65535 + 1e-12


def test_reports_and_envelopes_survive_the_wire():
    belief = np.random.default_rng(0).random(40)
    belief /= belief.sum()
    ids, rejected, back = wire.decode_report(wire.encode_report([3, 7], {"tag": 2, "replay": 5}, belief), 40)
    assert ids == [3, 7] and rejected["tag"] == 2 and rejected["replay"] == 5 and rejected["short"] == 0
    np.testing.assert_array_equal(back, belief)
    assert wire.unwrap(wire.wrap(9, -0.05, b"abc")) == (9, -0.05, b"abc")
    with pytest.raises(wire.WireError, match="envelope"):
        wire.unwrap(struct.pack(">Id", 1, float("nan")))


def test_every_shipped_message_fits_in_64_bytes():
    """The largest broadcast each shipped configuration can make (the deepest adjacent sensing)."""
    for name in builtin_names():
        if name.startswith("fly_"):
            continue  # continuous flights (massol fly) broadcast through their own radio, not massol swarm
        sweep = load_scenario(name)
        for _, sc in (sweep.points() or [({}, sweep.base)]):
            n = 1 + 3 * sc.adjacent_depth
            if sc.broadcast == "sets":
                payload = wire.encode_set_probs(np.full(sc.sets, 1.0 / sc.sets))
            elif sc.world_kind == "semantic":  # views: tiles x variants (one per query map; Longmont has 2) x 8
                views = sc.rows * sc.cols * (len(sc.semantic_queries) if sc.semantic_queries else 2) * 8
                payload = wire.encode_observation(ViewObservation(np.full(n, views - 1), np.ones(n, bool),
                                                                  sc.adjacent_depth), views=views,
                                                  counts=np.full(n, 300))
            else:
                payload = wire.encode_observation(SetObservation(np.full(n, sc.sets - 1), sc.adjacent_depth), sc.sets)
            size = len(wire.encode_frame(KEY, wire.RAW, 254, 2 ** 32 - 1, 2 ** 32 - 1, payload))
            assert size <= 64, f"{name}: a message of {size} bytes"


def test_a_short_key_file_is_refused(tmp_path):
    (tmp_path / "k").write_bytes(b"short")
    with pytest.raises(wire.MassolError, match="at least 16"):
        wire.read_key(tmp_path / "k")


# --- radio ---------------------------------------------------------------------------------------------------------

def test_attack_options_are_checked():
    assert Attacks.parse("forged:0.2,replay:0.2,garbage:0.1") == Attacks(0.2, 0.2, 0.1)
    for bad in ("forged", "forged:2", "bogus:0.1", "replay:x"):
        with pytest.raises(RadioError):
            Attacks.parse(bad)


def test_forged_frames_never_verify_and_replays_come_from_earlier_steps():
    radio = Radio(RadioConfig(duplicate=0.5), Attacks(forged=1.0, replay=1.0, garbage=1.0), np.random.default_rng(1))
    v = wire.Verifier(KEY, range(4), wire.BROADCAST_TYPES)
    kinds = []
    genuine = []
    for t in range(30):
        frame = wire.encode_frame(KEY, wire.RAW, t % 4, t, t, b"\x10\x23")
        genuine.append(frame)
        for d in radio.deliveries(frame, np.array([True, False]), np.array([(t + 1) % 4, (t + 2) % 4])):
            kinds.append(d.kind)
            if d.kind == "forged":
                with pytest.raises(wire.WireError, match="tag"):
                    v.check(d.frame)
            if d.kind == "replay":
                assert d.frame in genuine[:-1]
        radio.end_step()
    assert kinds.count("genuine") == 30 and kinds.count("forged") == 60 and kinds.count("garbage") == 60
    assert kinds.count("replay") == 58 and 0 < kinds.count("duplicate") < 30


def test_radio_keys_are_validated():
    base = {"agents": 2}
    assert parse_sweep({**base, "radio": {"loss": 0.2, "range_limit": 3.0}}).base.radio_loss == 0.2
    for bad in ({"loss": 1.5}, {"delay": -1.0}, {"range_limit": 0.0}, {"nope": 1}):
        with pytest.raises(ConfigError, match="radio"):
            parse_sweep({**base, "radio": bad})


# --- one agent, no sockets ----------------------------------------------------------------------------------------

def test_a_listener_rebuilds_the_raw_message_from_the_observation():
    """The observation on the wire gives the listener the broadcaster's own raw-message distribution
    (section 5.7), and a step's messages fuse like the simulator's."""
    sc = load_scenario(CH5, {"agents": 2, "steps": 4, "runs": 1}).base
    fl = Flight(sc, np.array([0]), block=1)
    listener = LiveAgent(sc, 1, KEY)
    world = LiveWorld.build(sc, 0)
    broadcaster = Agent(world.model, world.sensor, world.broadcast, world.ranging,
                        odometry_accuracy=sc.odometry_accuracy)
    emulator_seq = 0
    for t in range(4):
        moves = fl.move(t)
        odo = fl.odometry(moves, t)
        depth, tr, tc, on_map, u = fl.seen(t)
        obs = world.runs.observe(tr, tc, on_map, fl.state.heading, u, depth)
        broadcaster.predict(int(odo[0, 0]))
        broadcaster.observe(_one_agent(obs, 0))
        emulator_seq += 1
        step = wire.encode_frame(KEY, wire.STEP, wire.EMULATOR_ID, emulator_seq, t,
                                 wire.encode_step(int(odo[0, 1]), _one_agent(obs, 1), world.sets))
        frame, _ = listener.control_check.check(step)
        listener.step(t, frame.payload)
        kind, body = world.broadcast_payload(broadcaster, _one_agent(obs, 0))
        air = wire.encode_frame(KEY, kind, 0, t + 1, t, body)
        assert len(air) <= 64
        listener.on_radio(wire.wrap(t, 2.5, air))
        listener.on_radio(wire.wrap(100 + t, 2.5, air))  # a duplicate
        listener.on_radio(wire.wrap(200 + t, 2.5, b"\x01" * 30))  # garbage
        (sender, _, message, _), = listener.buffer[t]
        np.testing.assert_allclose(message.tile_probs, broadcaster.message().tile_probs, rtol=0, atol=1e-15)
        ids, rejected, belief = wire.decode_report(
            wire.parse_frame(KEY, listener.end(t)).payload, int(np.prod(world.model.shape)))
        assert ids == [t] and belief.shape == (int(np.prod(world.model.shape)),)
    assert listener.rejected["replay"] == 4 and listener.rejected["tag"] + listener.rejected["type"] \
        + listener.rejected["version"] == 4
    listener.on_radio(wire.wrap(7, 1.0, wire.encode_frame(KEY, wire.RAW, 0, 50, 1, body)))
    assert listener.rejected["stale"] == 1


# --- whole swarms on the loopback ---------------------------------------------------------------------------------

def _scenario(tmp_path: Path, agents: int, steps: int, extra: str = "") -> Path:
    text = CH5.read_text()
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        lines.append({"agents": f"agents = {agents}", "steps": f"steps = {steps}", "runs": "runs = 2"}.get(key, line))
    path = tmp_path / "live.toml"
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def _agent_processes(marker: str) -> list[int]:
    """Pids of live processes whose command line mentions ``marker``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                state = (entry / "stat").read_text().split()[2]
            except OSError:
                continue
            if marker in cmd and " agent --config " in cmd and state != "Z":
                pids.append(int(entry.name))
    return pids


def test_a_swarm_flies_the_simulators_flight(tmp_path):
    """The same scenario and run through massol swarm (loss 30 % on the radio) and massol simulate
    (drop_rate 30 %): the radio loses the messages the simulator loses, the ranges are the same draws and
    a raw message carries the observation exactly, so every agent's metrics agree to 1e-12."""
    from massol.app.swarm import live_scenario, swarm
    from massol.sim.harness import simulate

    config = _scenario(tmp_path, 3, 16, "")
    config.write_text(config.read_text().replace('[cooperation]', '[cooperation]\ndrop_rate = 0.3'))
    res = swarm(str(config), 3, run=1, json_out=tmp_path / "s.json")
    sc, _ = live_scenario(str(config), 3)
    sim = simulate(sc)
    assert res["packets"]["lost"] > 0 and res["packets"]["rejected_total"] == 0
    for row in res["agents"]:
        assert row["alive"] and row["steps"] == 16
        for name in ("fraction_correct", "distance_error", "heading_error", "steps_to_first_match",
                     "entropy_remaining", "map_confidence"):
            assert row[name] == pytest.approx(float(sim.per_agent[name][1, row["id"] - 1]), abs=1e-12), name
    assert json.loads((tmp_path / "s.json").read_text())["config"]["cooperation.drop_rate"] == 0.3
    assert not _agent_processes(str(config))


def test_a_set_message_swarm_matches_the_simulator_up_to_quantization(tmp_path):
    """Set probabilities travel as u16 (an error of at most 1/65535 each): the swarm's estimates
    follow the simulator's flight almost exactly."""
    from massol.app.swarm import live_scenario, swarm
    from massol.sim.harness import simulate

    text = (ROOT / "configs" / "fig3_3.toml").read_text()
    for key, value in (("p", "0.8"), ("agents", "3"), ("steps", "30"), ("runs", "1")):
        text = "\n".join(f"{key} = {value}" if line.split("=")[0].strip() == key else line
                         for line in text.splitlines())
    config = tmp_path / "sets.toml"
    config.write_text(text + "\n")
    res = swarm(str(config), 3)
    sim = simulate(live_scenario(str(config), 3)[0])
    assert res["message_bytes_max"] == wire.MIN_FRAME + 2 * 5
    for row in res["agents"]:
        k = row["id"] - 1
        assert row["fraction_correct"] == pytest.approx(float(sim.per_agent["fraction_correct"][0, k]), abs=2 / 30)
        assert row["map_confidence"] == pytest.approx(float(sim.per_agent["map_confidence"][0, k]), abs=1e-2)


def test_a_swarm_under_attack_accepts_nothing_forged_or_replayed(tmp_path):
    config = _scenario(tmp_path, 4, 16, "\n[radio]\nduplicate = 0.2\nreorder = 0.3\njitter = 0.002\n")
    out = tmp_path / "attack.json"
    rc = main(["swarm", "--config", str(config), "--agents", "4", "--inject", "forged:0.3,replay:0.3,garbage:0.2",
               "--kill", "4@0.5", "--json", str(out), "--quiet"])
    assert rc == 0
    d = json.loads(out.read_text())
    assert set(d) >= {"agents", "packets", "message_bytes_max", "config"}
    p = d["packets"]
    assert {"sent", "delivered", "accepted", "rejected", "accepted_forged", "accepted_replayed"} <= set(p)
    assert p["accepted_forged"] == 0 and p["accepted_replayed"] == 0
    # With jitter a duplicate may overtake its original: then the copy is fused and the original dropped.
    assert min(p["injected"].values()) > 0 and p["duplicated"] > 0
    assert p["rejected"]["tag"] >= p["injected"]["forged"] - 2  # forged frames die on the tag (a few in flight at a kill)
    assert p["rejected"]["replay"] >= p["duplicated"] - 2
    assert p["accepted"] == sum(a["accepted"] for a in d["agents"])
    # Every genuine delivery is fused: 16 steps of 3 listeners while 4 fly, 2 after agent 4 died at step 8.
    assert p["accepted"] == 8 * 4 * 3 + 8 * 3 * 2
    assert 19 < d["message_bytes_max"] <= 64
    by_id = {a["id"]: a for a in d["agents"]}
    assert by_id[4]["alive"] is False and by_id[4]["killed"] is True and by_id[4]["steps"] == 8
    assert all(by_id[k]["alive"] and by_id[k]["steps"] == 16 for k in (1, 2, 3))
    assert d["survivors"]["count"] == 3
    assert not _agent_processes(str(config))


@pytest.mark.parametrize("args,fragment", [
    (["--inject", "bogus:0.1"], "--inject"),
    (["--kill", "9@0.5"], "--kill"),
    (["--kill", "2@1.5"], "--kill"),
    (["--agents", "0"], "--agents"),
])
def test_swarm_refuses_bad_options(args, fragment, capsys, tmp_path):
    argv = ["swarm", "--config", str(CH5), "--agents", "2", "--json", str(tmp_path / "x.json"), "--quiet"]
    if args[0] == "--agents":
        argv[argv.index("--agents") + 1] = args[1]
        args = []
    rc = main(argv + args)
    assert rc == 2
    assert fragment in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_swarm_refuses_a_sweep(capsys):
    assert main(["swarm", "--config", "fig3_3", "--agents", "2", "--quiet"]) == 2
    assert "one scenario point" in capsys.readouterr().err


def _sigint_as_at_a_terminal():
    # A test run started in the background by a shell without job control
    # inherits SIGINT ignored, and Python keeps an inherited SIG_IGN: the
    # swarm would never see this test's Ctrl-C.  A terminal's foreground
    # program has the default disposition; give the swarm that.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_the_swarm_and_every_agent(tmp_path):
    config = _scenario(tmp_path, 3, 100000, "\n[radio]\nwindow = 0.05\n")
    proc = subprocess.Popen([sys.executable, "-m", "massol", "swarm", "--config", str(config), "--agents", "3",
                             "--json", str(tmp_path / "never.json")], stderr=subprocess.DEVNULL, env=dict(os.environ),
                            preexec_fn=_sigint_as_at_a_terminal)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(_agent_processes(str(config))) < 3:
            time.sleep(0.1)
        assert len(_agent_processes(str(config))) == 3
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 130
    time.sleep(0.2)
    assert not _agent_processes(str(config))
    assert not (tmp_path / "never.json").exists()


def test_a_cancel_that_arrives_with_a_packet_is_not_swallowed():
    # Ctrl-C cancels the swarm's task; asyncio.wait_for on Python 3.11 drops a
    # cancel that lands as the awaited packet does, and the swarm flew on.
    from massol.live.common import get_within

    async def trial():
        queue: asyncio.Queue = asyncio.Queue()
        task = asyncio.create_task(get_within(queue, 10.0))
        await asyncio.sleep(0)
        queue.put_nowait(b"packet")
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return queue.qsize()

    assert asyncio.run(trial()) == 1  # the packet stays for whoever reads next

    async def timed_out():
        return await get_within(asyncio.Queue(), 0.01)

    assert asyncio.run(timed_out()) is None


@pytest.mark.parametrize("policy,agents", [("cooperative", 3), ("landing", 1)])
def test_a_guided_swarm_flies_the_guided_simulators_flight(tmp_path, policy, agents):
    """Each agent process chooses its own moves (PLAN / COMMAND frames) from its own belief and the
    messages it fused; the emulator flies them at the truth with the simulator's fallback.  With the
    tie-break uniform of the flight's walk stream, the moves, and so every metric, are massol
    simulate's with the same policy (to 1e-12); and they are not the random walk's."""
    from massol.app.swarm import live_scenario, swarm
    from massol.sim.harness import simulate

    config = _scenario(tmp_path, agents, 16, "")
    config.write_text(config.read_text().replace('[cooperation]', '[cooperation]\ndrop_rate = 0.3'))
    res = swarm(str(config), agents, run=1, guidance=policy)
    sc, _ = live_scenario(str(config), agents, guidance=policy)
    assert sc.guidance == policy
    sim = simulate(sc)
    walk = simulate(live_scenario(str(config), agents)[0])
    assert res["packets"]["rejected_total"] == 0
    differs = False
    for row in res["agents"]:
        k = row["id"] - 1
        assert row["alive"] and row["steps"] == 16
        for name in ("fraction_correct", "distance_error", "heading_error", "entropy_remaining", "map_confidence"):
            assert row[name] == pytest.approx(float(sim.per_agent[name][1, k]), abs=1e-12), name
        differs |= abs(row["entropy_remaining"] - float(walk.per_agent["entropy_remaining"][1, k])) > 1e-9
    assert differs
    assert not _agent_processes(str(config))


def test_plan_and_command_frames_are_validated():
    assert wire.decode_plan(wire.encode_plan(0.25)) == 0.25
    assert wire.decode_command(wire.encode_command(5), 6) == 5
    for bad in (struct.pack(">d", 1.0), struct.pack(">d", float("nan")), struct.pack(">d", -0.1), b"\x00" * 7):
        with pytest.raises(wire.WireError, match="payload"):
            wire.decode_plan(bad)
    for bad in (struct.pack(">h", 6), struct.pack(">h", -1), b"\x00"):
        with pytest.raises(wire.WireError, match="payload"):
            wire.decode_command(bad, 6)
    with pytest.raises(ValueError):
        wire.encode_plan(1.5)


def test_a_walking_agent_refuses_a_plan_and_a_guided_one_answers_with_a_legal_move():
    walker = LiveAgent(load_scenario(str(CH5), {"agents": 2}).base, 0, KEY)
    with pytest.raises(wire.WireError, match="type"):
        walker.plan(0, wire.encode_plan(0.5))
    guided = LiveAgent(load_scenario(str(CH5), {"agents": 2, "guidance.policy": "information"}).base, 0, KEY)
    frame = wire.parse_frame(KEY, guided.plan(0, wire.encode_plan(0.5)))
    assert frame.kind == wire.COMMAND and 0 <= wire.decode_command(frame.payload, guided.world.model.n_moves) < 6


def test_swarm_refuses_a_bad_guidance(capsys, tmp_path):
    rc = main(["swarm", "--config", str(CH5), "--agents", "2", "--guidance", "greedy", "--json",
               str(tmp_path / "x.json"), "--quiet"])
    assert rc == 2 and "guidance.policy" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
