"""The Monte Carlo harness: reproducibility, failure modes, and the dissertation's qualitative claims."""

from dataclasses import replace

import numpy as np
import pytest

from massol.sim.scenario import Scenario
from massol.sim.flight import transmit_schedule
from massol.sim.harness import simulate

SMALL = Scenario(p=0.8, agents=3, runs=24, steps=30, seed=5)
CH5 = Scenario(p=0.6, agents=2, runs=12, steps=24, motion="nonholonomic", odometry_accuracy=0.9,
               adjacent_depth=3, broadcast="raw", world_kind="correlated", seed=3)


@pytest.mark.parametrize("sc", [SMALL, CH5], ids=["fig3_3-like", "ch5-like"])
def test_results_do_not_depend_on_batching(sc):
    a = simulate(sc)
    b = simulate(sc, chunk=5)
    for name in a.per_agent:
        # equal up to BLAS round-off (batched products may sum in another order)
        np.testing.assert_allclose(a.per_agent[name], b.per_agent[name], rtol=1e-9, atol=1e-12)


def test_results_do_not_depend_on_worker_count():
    a = simulate(SMALL, chunk=6)
    b = simulate(SMALL, chunk=6, workers=2)
    for name in a.per_agent:
        np.testing.assert_array_equal(a.per_agent[name], b.per_agent[name])


def test_ring_method_does_not_change_results():
    a = simulate(SMALL, ring_method="table")
    b = simulate(SMALL, ring_method="fft")
    np.testing.assert_allclose(a.per_agent["distance_error"], b.per_agent["distance_error"], atol=1e-12)


def test_all_messages_lost_is_flying_alone():
    """Common random numbers: agent 0 flies the same path whatever the agent
    count, so with every message dropped it must match the 1-agent run exactly."""
    alone = simulate(replace(SMALL, agents=1))
    lost = simulate(replace(SMALL, drop_rate=1.0))
    silent = simulate(replace(SMALL, silent_agents=3, silent_after=0.0))
    for name in ("fraction_correct", "distance_error", "entropy_remaining"):
        np.testing.assert_array_equal(lost.per_agent[name][:, 0], alone.per_agent[name][:, 0])
        np.testing.assert_array_equal(silent.per_agent[name], lost.per_agent[name])


def test_transmit_schedule():
    sc = replace(SMALL, agents=4, steps=8, silent_agents=1, silent_after=0.5, late_agents=1, join_after=0.25)
    tx = transmit_schedule(sc)
    assert tx[:, :2].all()
    assert tx[:4, 3].all() and not tx[4:, 3].any()      # silent after half the flight
    assert not tx[:2, 2].any() and tx[2:, 2].all()      # joins after a quarter


def test_more_agents_beat_fewer():
    """Figures 3-3/3-4: each added agent raises accuracy and lowers distance
    error, by many standard errors at 300 runs."""
    rows = [simulate(replace(SMALL, agents=k, runs=300, steps=60)).summary() for k in (1, 2, 4)]
    for a, b in zip(rows, rows[1:]):
        se = np.hypot(a["fraction_correct_se"], b["fraction_correct_se"])
        assert b["fraction_correct"] - a["fraction_correct"] > 4 * se
        se = np.hypot(a["distance_error_se"], b["distance_error_se"])
        assert a["distance_error"] - b["distance_error"] > 4 * se


def test_in_the_one_set_world_more_agents_bring_nothing():
    """Section 3.6.2 control: a homogeneous world, edge-free setup.  No agent
    count finds its tile more often than a blind guess of the tile a random
    walk visits most (its stationary law is proportional to the number of
    legal moves).  What more agents bring here is only the finite map's
    geometry (a range alone makes tiles far from the map's edge likelier),
    each sender's latest range counted once: it never reaches the blind
    guess, and it never makes the belief worse than a lone agent's in log
    score (tests/test_simulate.py's calibration test of the control checks
    it is not falsely confident)."""
    from massol.core.grid import region_mask
    from massol.core.motion import MotionModel

    base = Scenario(p=1.0, runs=300, steps=40, world_kind="homogeneous", sets=1, rows=20, cols=20, inner=(6, 6))
    n_legal = MotionModel(20, 20, "free").legal(region_mask(20, 20, (6, 6))).sum(axis=-1)[..., 0]
    blind_guess = n_legal.max() / n_legal[region_mask(20, 20, (6, 6))].sum()
    rows = {k: simulate(replace(base, agents=k)).summary() for k in (1, 2, 4)}
    for k, r in rows.items():
        assert r["fraction_correct"] <= blind_guess + 3 * r["fraction_correct_se"] + 1e-9, k
    assert rows[4]["log_score"] <= rows[2]["log_score"] + 0.05 and rows[2]["log_score"] <= rows[1]["log_score"] + 0.05


def test_in_the_one_set_control_cooperation_is_never_falsely_confident():
    """The 1-set control (section 3.6.2) on a small run count: with nothing
    to see, 4 agents are never worse than a uniform belief in log score nor
    worse than one agent, never confidently wrong, and calibrated.  (A ring
    multiplied in afresh every step piled up on the map's centre: 13.7 bits
    paid against 9.8 for a uniform belief on 30x30.)"""
    base = Scenario(p=1.0, runs=40, steps=40, world_kind="homogeneous", sets=1, rows=16, cols=16, inner=(6, 6),
                    epsilon=0.01)
    rows = {k: simulate(replace(base, agents=k)).summary() for k in (1, 4)}
    for r in rows.values():
        assert r["log_score"] <= np.log2(16 * 16) + 0.1
        assert r["confident_wrong"] <= 0.01 and r["calibration_error"] <= 0.1
    assert rows[4]["log_score"] <= rows[1]["log_score"] + 0.05


def test_a_lone_agent_with_nothing_to_see_holds_exactly_its_motion_models_prior():
    """With one set and no partner, the whole pipeline (sense, predict, tie-free estimate) must
    leave the belief at ``u T^t``: the uniform start moved t times by the free walk (section
    3.6.1), with ``T`` built here cell by cell as a dense matrix.  That law is not flat (a tile
    on the edge has fewer legal moves, and mass that leaves the edge lands next to it first), so
    the lone agent's MAP sits one tile off the map's edge: the 1-set control's 0.47 distance
    error of one agent, worse than a blind guess (tools/control_1set_audit.py)."""
    from massol.sim.harness import trace

    H = W = 9
    sc = Scenario(p=1.0, agents=1, runs=3, steps=25, world_kind="homogeneous", sets=1, rows=H, cols=W,
                  inner=(3, 3), seed=4)
    T = np.zeros((H * W, H * W))
    for r in range(H):
        for c in range(W):
            dest = [(r + dr, c + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)
                    if 0 <= r + dr < H and 0 <= c + dc < W]
            for r2, c2 in dest:
                T[r2 * W + c2, r * W + c] = 1.0 / len(dest)
    prior = np.full(H * W, 1.0 / (H * W))
    expected = []
    for _ in range(sc.steps):
        prior = T @ prior
        expected.append(prior.reshape(H, W))
    for run in range(sc.runs):
        belief = trace(sc, run)["belief"][:, 0]
        np.testing.assert_allclose(belief, np.stack(expected), rtol=1e-12, atol=1e-15)
    edge = np.minimum(np.minimum(np.arange(H)[:, None], H - 1 - np.arange(H)[:, None]),
                      np.minimum(np.arange(W), W - 1 - np.arange(W)))
    late = expected[-1]
    assert edge.flat[np.flatnonzero(late >= late.max() * (1 - 1e-9))].tolist() == [1] * 4


def test_gaussian_ranging_with_underestimated_noise_never_collapses():
    """Unbounded ranging noise much larger than the hard ring would accept:
    the Gaussian model with its outlier floor keeps every belief finite and
    normalised, and still beats flying alone."""
    sc = replace(SMALL, agents=3, runs=60, steps=80, ranging_noise="gaussian", sigma=1.0)
    res = simulate(sc)
    alone = simulate(replace(sc, agents=1))
    assert all(np.isfinite(v[~np.isnan(v)]).all() for v in res.per_agent.values())
    assert res.summary()["distance_error"] < alone.summary()["distance_error"]


def test_chapter5_model_runs_and_cooperation_helps():
    sc = replace(CH5, runs=40, steps=80)
    one = simulate(replace(sc, agents=1)).summary()
    three = simulate(replace(sc, agents=3)).summary()
    assert 0 <= one["heading_error"] <= 0.5
    assert three["fraction_correct"] > one["fraction_correct"]
    assert three["entropy_remaining"] < one["entropy_remaining"]


def test_costliest_calls_first_outputs_in_call_order():
    """The process executor dispatches by decreasing cost (less idling at the end of a sweep) but
    yields the outputs in the order of the calls, whatever the costs."""
    from massol.sim import executors

    calls = [(pow, (i, 2)) for i in range(7)]
    for costs in ([1, 5, 2, 2, 9, 0, 3], [0] * 7, list(range(7))):
        assert list(executors.execute(calls, workers=2, costs=costs)) == [i * i for i in range(7)]
    with pytest.raises(ValueError, match="6 costs for 7 calls"):
        list(executors.execute(calls, workers=2, costs=[1] * 6))


def test_a_failing_call_raises_in_the_caller():
    """A call that raises, whether this process or a worker computes it, raises its error
    from the executor; the calls before it were yielded."""
    from massol.sim import executors

    for bad in (0, 3, 6):
        calls = [(int, ("x",)) if i == bad else (pow, (i, 2)) for i in range(7)]
        got = []
        with pytest.raises(ValueError, match="invalid literal"):
            for out in executors.execute(calls, workers=2):
                got.append(out)
        assert got == [i * i for i in range(bad)]


def test_a_failing_call_raises_with_costs_too():
    """With the costliest calls first a failure still raises (no wait for calls never started)."""
    from massol.sim import executors

    calls = [(int, ("x",)) if i == 2 else (pow, (i, 2)) for i in range(7)]
    with pytest.raises(ValueError, match="invalid literal"):
        list(executors.execute(calls, workers=2, costs=[1, 1, 9, 1, 1, 1, 1]))


@pytest.mark.parametrize("kind", ["uniform", "correlated", "homogeneous"])
def test_a_runs_world_is_drawn_once_per_process_and_is_the_runs_own(kind, monkeypatch):
    """The world cache gives each run the world its own generator draws, the same array on a second
    call (another point of the sweep), a different one for other keys, and stays within its budget."""
    from massol.sim import worlds
    from massol.sim.streams import world_rng

    monkeypatch.setattr(worlds, "_worlds", worlds.OrderedDict())
    monkeypatch.setattr(worlds, "_worlds_bytes", 0)
    sc = Scenario(rows=6, cols=7, sets=4, world_kind=kind, seed=3)
    first = worlds.run_set_world(sc, 5)
    assert np.array_equal(first, worlds.draw_set_world(sc, world_rng(3, 5))) and not first.flags.writeable
    assert worlds.run_set_world(replace(sc, p=0.6, agents=3), 5) is first  # another point: the same world
    if kind != "homogeneous":
        assert not np.array_equal(worlds.run_set_world(replace(sc, seed=4), 5), first)
        assert not np.array_equal(worlds.run_set_world(sc, 6), first)
    assert worlds.run_set_world(replace(sc, rows=5), 5).shape == (5, 7)
    monkeypatch.setattr(worlds, "WORLD_CACHE_BYTES", 3 * first.nbytes)
    for run in range(10):
        worlds.run_set_world(sc, run)
    assert worlds._worlds_bytes <= 3 * first.nbytes and len(worlds._worlds) <= 3
    labels = worlds.SetWorldModel(sc).runs(np.array([9, 0, 9])).labels
    assert labels.flags.writeable and np.array_equal(labels[0], labels[2])
    assert np.array_equal(labels[1], worlds.draw_set_world(sc, world_rng(3, 0)))


FREED_BLOCKS = """
import resource
import numpy as np
from massol.sim.memory import keep_freed_pages
tuned = keep_freed_pages()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for kb in range(256, 4096, 128):  # each block larger than the last, freed before the next (a step's arrays)
    block = np.empty(kb << 10, dtype=np.uint8)
    block[::4096] = 1  # touch every page
    del block
print(tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(__import__("platform").libc_ver()[0] != "glibc", reason="the allocator tuning is glibc's mallopt")
def test_a_chunk_process_reuses_the_memory_it_frees():
    """keep_freed_pages: blocks freed between steps are reused, not faulted in afresh from the
    kernel; MASSOL_KEEP_FREED_MEMORY=0 leaves glibc's defaults (every block a new mapping)."""
    import os
    import subprocess
    import sys

    def faults(env):
        out = subprocess.run([sys.executable, "-c", FREED_BLOCKS], env={**os.environ, **env}, check=True,
                             capture_output=True, text=True, timeout=120).stdout.split()
        return out[0] == "True", int(out[1])

    (tuned, kept), (untuned, default) = faults({}), faults({"MASSOL_KEEP_FREED_MEMORY": "0"})
    assert tuned and not untuned
    pages = sum(kb << 10 for kb in range(256, 4096, 128)) // 4096
    assert default > pages // 2  # glibc's defaults: most blocks are fresh pages
    assert 4 * kept < default  # reused: only the heap's growth faults


FORKED_WORKERS = """
import os, signal, sys, threading, time
from massol.sim import executors

executors._marker = "set in the parent after its imports"

def where(i):  # which process computed call i, and whether it has the parent's memory
    time.sleep(0.02)
    return i * i, os.getpid(), getattr(sys.modules["massol.sim.executors"], "_marker", None)

def fails(i):
    if i == 3:
        raise ValueError("call 3 fails")
    return where(i)

def run(f):
    out = list(executors.execute([(f, (i,)) for i in range(8)], workers=2))
    assert [o[0] for o in out] == [i * i for i in range(8)], out
    return {pid: marker for _, pid, marker in out if pid != os.getpid()}

if os.environ.get("MASSOL_FORK_WORKERS") == "0":
    print("off", set(run(where).values()) == {None})
    sys.exit()
first, second = run(where), run(where)
print("forked", set(first.values()) == {executors._marker}, "reused", first == second)
try:
    run(fails)
except ValueError:
    pass
third = run(where)
print("refork", set(third) != set(first) and set(third.values()) == {executors._marker})
executors._forget(executors._forked.get("pool"), stop=True)
stop = threading.Event()
threading.Thread(target=stop.wait).start()  # another thread: forking would be unsafe, loky spawns
print("spawned", set(run(where).values()) == {None})
stop.set()
"""


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="workers are forked on Linux only")
def test_workers_are_forked_kept_and_replaced():
    """On Linux, from a process with one thread, the sweep's workers are forked (they have this
    process's memory: no second import of numba and the kernels), kept for the next sweep, forked
    afresh after a failed sweep (whose workers are stopped); with another thread alive, or with
    MASSOL_FORK_WORKERS=0, loky spawns them."""
    import os
    import subprocess
    import sys

    def run(**env):
        return subprocess.run([sys.executable, "-c", FORKED_WORKERS], check=True, capture_output=True, text=True,
                              env={**os.environ, **env}, timeout=180).stdout.split()

    assert run() == ["forked", "True", "reused", "True", "refork", "True", "spawned", "True"]
    assert run(MASSOL_FORK_WORKERS="0") == ["off", "True"]
