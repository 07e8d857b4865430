"""massol benchmarks: ratios against a baseline run in the same process.

    python bench/run.py --json OUT [--quick] [--only KEY ...]

Writes {"filterpy_ratio", "fig3_3_sweep_s", "ch5_sweep_s", "big_map_step_s", ...} and prints
each against its target (issue #14, on the 2-core reference machine): filterpy_ratio >= 50,
fig3_3_sweep_s <= 8, ch5_sweep_s <= 40, fig3_6_sweep_s <= 40, big_map_step_s <= 0.08,
big_map_1000_step_s <= 1.5, classify_ms_per_image <= 15.  ``--only KEY ...`` runs some of them
(guidance_ms gives both guidance keys).  The sweeps run on every core (joblib workers, one
BLAS thread each); the other keys run in this process.

* filterpy_ratio: time per run-step of single-agent, heading-free 10x10 filtering done run by run
  with filterpy.discrete_bayes.predict/update, over the same work through the step massol's batched
  engine runs for a set sensor (massol.core.filter.predict_update_linear, which
  steps.predict_and_sense calls: the box prediction and the product fused; the median of three
  timings), handed the same linear likelihoods (same transition kernel, same random observations;
  outputs checked equal to 1e-9 here), over the 1000 runs x 100 steps of one figure 3-3 point.
  filterpy_ratio_two_calls is the same against the prediction and then the log-domain update (an exp
  per state), the step this key timed until session 12.
* fig3_3_sweep_s: the full figure 3-3 sweep, configs/fig3_3.toml (3 p x 4 agent counts x 1000 runs x 100 steps).
* ch5_sweep_s: configs/ch5_synthetic.toml (1000 runs x 400 steps x 1-4 agents, 10x10 x 8 headings).
* fig3_6_sweep_s: configs/fig3_6.toml (30x30 with the agents inside the central 10x10, 3 p x 4 agent
  counts x 1000 runs x 100 steps).
* big_map_1000_step_s: one step of the sparse belief (massol.agent.sparse) for 4 flying agents on a
  1000x1000 x 8 map (odometry, depth-3 sensing, 3 raw messages each), with its tracemalloc and RSS peaks.
* classify_ms_per_image: the default classifier (EfficientNet-Lite0 through onnxruntime), batches of 32
  Longmont tiles, CPU; printed beside eager PyTorch on the same images (target <= 30 ms, the
  dissertation's Places-CNN took 300 ms per image on a laptop GPU).
* likelihood_ms_20x20: one observation's descriptor (1000 category probabilities) against a 400-tile
  map: Euclidean distances and eq. 5.2's likelihood.
* guidance_ms_10x10, guidance_ms_200x200: one information-guidance decision (one-step lookahead over the
  6 unicycle moves, depth-3 set sensing) for one agent on a 10x10 x 8 and a 200x200 x 8 map.
* big_map_step_s: one filter step (predict with odometry, depth-3 sensing, 3 incoming raw messages
  each) for 4 agents on a 200x200 x 8 map.
* fly_s: one fly_longmont run of a 4-agent team, 400 steps (massol fly: every frame rendered from the
  WorldView-2 image and classified, one massol.Agent per parafoil, radio messages; target <= 60 s);
  the maps are read from the cache first (``massol data --prepare 10x10``), not timed.
* machine_probe_s: seconds for a fixed numpy sort, at the start, before each timed sweep and
  step key, and at the end.  This VM's speed drifts by a third and more between runs (the same
  kernel took 3.2 ms and 5.5 ms half an hour apart); the probe says in which spell a key ran.  It
  changes no key and no target.
--quick scales the runs down (for a smoke test) and says so in the output.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def bench_filterpy(runs: int = 1000, steps: int = 100) -> dict:
    from filterpy import discrete_bayes as fp

    from massol.agent import steps as agent_steps
    from massol.core import grid
    from massol.core.filter import predict_update_linear, uniform_belief, update
    from massol.core.motion import MotionModel
    from massol.sensors import sets as sensing

    rng = np.random.default_rng(0)
    model = MotionModel(10, 10, "free")
    world = grid.uniform_world(10, 10, 5, rng)
    log_table = sensing.set_loglik_table(world, 5, 0.8)  # (5, 10, 10), what the set sensor hands the filter
    obs = rng.integers(0, 5, size=(runs, steps))
    log_liks = log_table[obs]  # (runs, steps, 10, 10): the same random observations for both
    liks = np.exp(log_liks)
    n_legal = model.legal_table.sum(axis=-1)[..., 0]
    kernel = np.ones((3, 3))

    t0 = time.perf_counter()
    ref = np.empty((runs, 10, 10))
    for r in range(runs):
        b = np.full((10, 10), 0.01)
        for t in range(steps):
            prior = fp.predict(b / n_legal, 0, kernel, mode="constant")  # T(x'|x) = 1/n_legal(x)
            b = fp.update(liks[r, t].ravel(), prior.ravel()).reshape(10, 10)
        ref[r] = b
    t_fp = time.perf_counter() - t0

    # massol as its batched engine runs this step (steps.predict_and_sense -> the fused
    # predict_update_linear of a set sensor's linear likelihood), handed the same likelihoods as
    # filterpy, laid out step-major as the engine holds one step's (runs, H, W) at a time
    by_step = np.ascontiguousarray(liks.transpose(1, 0, 2, 3))[..., None]  # (steps, runs, 10, 10, 1)
    fused_times, beliefs = [], []
    for _ in range(3):  # the median of three: a 40 ms loop is at the mercy of one slow moment
        t0 = time.perf_counter()
        b = uniform_belief((runs, 10, 10, 1))
        for t in range(steps):
            b = predict_update_linear(b, model, None, by_step[t]).posterior
        fused_times.append(time.perf_counter() - t0)
        beliefs.append(b)
    t_fused = float(np.median(fused_times))

    # the two calls of 0.1's step, kept for comparison with earlier sessions: the prediction, then
    # the log-domain update (an exp per state)
    t0 = time.perf_counter()
    b = uniform_belief((runs, 10, 10, 1))
    for t in range(steps):
        b = agent_steps.predict(b, model)
        b = update(b, log_liks[:, t, :, :, None]).posterior
    t_two = time.perf_counter() - t0
    beliefs.append(b)
    err = max(float(np.abs(x[..., 0] - ref).max()) for x in beliefs)
    if err > 1e-9:
        raise SystemExit(f"filterpy and massol disagree by {err:.3g} (> 1e-9)")
    return {"filterpy_ratio": t_fp / t_fused, "filterpy_us_per_run_step": 1e6 * t_fp / (runs * steps),
            "massol_us_per_run_step": 1e6 * t_fused / (runs * steps), "filterpy_max_abs_diff": err,
            "filterpy_ratio_two_calls": t_fp / t_two, "massol_two_calls_us_per_run_step": 1e6 * t_two / (runs * steps)}


def machine_probe(repeats: int = 5) -> float:
    """Seconds for a fixed piece of work (sorting 2**22 random float64 with numpy), the median of
    ``repeats``: printed beside every timed key, so that runs on a machine whose speed drifts
    (this VM's moves by a third and more between runs) can be compared.  It changes no key."""
    values = np.random.default_rng(0).random(2**22)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.sort(values)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_sweep(name: str, runs: int | None) -> float:
    from massol.sim.scenario import load_sweep
    from massol.sim.sweep import run_sweep

    overrides = {"runs": runs} if runs else None
    sweep = load_sweep(ROOT / "configs" / f"{name}.toml", overrides)
    t0 = time.perf_counter()
    run_sweep(sweep)
    return time.perf_counter() - t0


def bench_big_map(repeats: int = 3) -> float:
    """One agent step of the harness (massol.agent.steps) for 4 agents on a
    200x200 x 8 map: predict with odometry, depth-3 set sensing, 3 raw messages each
    (:func:`massol.agent.steps.received_rings`, the fusion and the position belief, as the simulator's step)."""
    from massol.agent import steps as agent_steps
    from massol.cooperation import RawBroadcast, RingGeometry
    from massol.cooperation.ranging import BoundedRanging
    from massol.core import motion
    from massol.core.filter import uniform_belief
    from massol.core.grid import correlated_world
    from massol.sensors.base import SetObservation
    from massol.sensors.sets import SetSensor

    rng = np.random.default_rng(1)
    H = W = 200
    K = 4
    world = correlated_world(H, W, 8, 6.0, rng)
    sensor = SetSensor(world[None, None], 8, 0.7)
    broadcast = RawBroadcast()
    ranging = BoundedRanging(0.1)
    model = motion.MotionModel(H, W, "nonholonomic")
    geometry = RingGeometry(H, W)
    belief = uniform_belief((1, K, H, W, 8))
    pos = rng.integers(50, 150, size=(K, 2))
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        belief = agent_steps.predict(belief, model, rng.integers(0, model.n_moves, size=(1, K)), 0.9)
        sensed = agent_steps.sense(belief, sensor, SetObservation(rng.integers(0, 8, size=(1, K, 10)), 3))
        belief = sensed.posterior
        q = broadcast.tile_distribution(broadcast.build(belief, sensed.likelihood))[0]  # (K, H, W)
        kk, hh = np.nonzero(~np.eye(K, dtype=bool))
        d = np.hypot(*(pos[kk] - pos[hh]).T) + rng.uniform(-0.1, 0.1, len(kk))
        # the simulator's message step (sim/localization.py): rings, evidence, trust mixtures, products
        rings = agent_steps.received_rings(q, d, ranging, geometry, belief[0].sum(axis=-1), kk, np.full(len(kk), 0.9),
                                           source=hh)
        belief = agent_steps.fuse_rings(belief, rings.message[None]).posterior
        agent_steps.position_belief(belief, rings.range[None])
        times.append(time.perf_counter() - t0)
    return float(np.median(times[1:]))


def bench_big_map_1000(repeats: int = 3, size: int = 1000, delta: float = 1e-9, warmup: int = 1) -> dict:
    """One agent step of the sparse step (massol.agent.sparse) for 4 agents on a
    ``size x size`` x 8 map: predict with odometry, depth-3 set sensing, 3 raw
    messages each (ring evidence with the outlier floor, trust 0.9, as in
    :func:`bench_big_map`), states holding all but ``delta`` of the mass kept.

    Unlike :func:`bench_big_map` (random labels), the agents fly: each walks
    legal random moves, reports its odometry (accuracy 0.9) and observes its
    seen tiles' sets through the sensor (p = 0.7), and the ranges are the
    true distances plus bounded noise, so the belief concentrates as in a
    flight.  The first step starts from the uniform belief (every state kept)
    and is not timed, as in :func:`bench_big_map`; the median of the next
    ``repeats`` steps is.  Peak memory: the largest total of live numpy and
    Python allocations (tracemalloc) during one more step, and the process's
    peak RSS (which includes the first, map-wide step).  Also printed: the
    median CPU time of a timed step (all threads; a loaded machine inflates
    wall time, not this) and every step's wall time, the first included."""
    import resource
    import tracemalloc

    from massol.agent import sparse as sparse_step
    from massol.cooperation import RawBroadcast, RingGeometry
    from massol.cooperation.ranging import BoundedRanging
    from massol.core import motion, sparse
    from massol.core.grid import correlated_world
    from massol.sensors.adjacent import seen_tiles
    from massol.sensors.base import SetObservation
    from massol.sensors.sets import SetSensor, observe_sets

    rng = np.random.default_rng(1)
    H = W = size
    K, D, sets, p, eps = 4, 8, 8, 0.7, 0.1
    world = correlated_world(H, W, sets, 6.0, rng)
    sensor = SetSensor(world, sets, p)
    broadcast = RawBroadcast()
    ranging = BoundedRanging(eps)
    model = motion.MotionModel(H, W, "nonholonomic")
    geometry = RingGeometry(H, W)
    truth = [[int(x) for x in rng.integers(size // 4, 3 * size // 4, size=2)] + [int(rng.integers(0, D))]
             for _ in range(K)]
    start = sparse.SparseBelief(np.arange(H * W * D), np.full(H * W * D, 1.0 / (H * W * D)), (H, W, D))
    beliefs = [start] * K
    kk, hh = np.nonzero(~np.eye(K, dtype=bool))

    def fly(k):
        r, c, h = truth[k]
        legal = [m for m in range(model.n_moves)
                 if 0 <= r + model.move_offset(m, h)[0] < H and 0 <= c + model.move_offset(m, h)[1] < W]
        m = int(rng.choice(legal))
        dr, dc = model.move_offset(m, h)
        truth[k] = [r + dr, c + dc, (h + model.move_turn(m)) % D]
        reported = int(motion.report_odometry(np.array(m), model.n_moves, 0.9, rng.random(), rng.random()))
        tr, tc, on = seen_tiles(H, W, truth[k][0], truth[k][1], truth[k][2], 3)
        true_sets = np.where(on, world[np.clip(tr, 0, H - 1), np.clip(tc, 0, W - 1)], 0)
        labels = np.where(on, observe_sets(true_sets, sets, p, rng.random(on.shape), rng.random(on.shape)), -1)
        return reported, SetObservation(labels, 3)

    def step(beliefs):
        qs, out = [], []
        for k in range(K):
            reported, observation = fly(k)
            b = sparse_step.predict(beliefs[k], model, reported, 0.9)
            res = sparse_step.sense(b, sensor, observation, delta=delta)
            qs.append(broadcast.tile_distribution(broadcast.build(None, res.likelihood)))
            out.append(res.belief)
        pos = np.array([t[:2] for t in truth])
        d = np.hypot(*(pos[kk] - pos[hh]).T) + rng.uniform(-eps, eps, len(kk))
        for k in range(K):
            prod = np.ones(len(out[k].index))
            for j in np.flatnonzero(kk == k):
                ev, _ = sparse_step.trusted(sparse_step.ring_evidence(out[k], qs[hh[j]], d[j], ranging, geometry), 0.9)
                prod *= ev.at_states()
            out[k], _ = sparse_step.fuse_rings(out[k], prod, delta=delta)
        return out

    times, cpu = [], []
    for _ in range(repeats + warmup):
        t0, c0 = time.perf_counter(), time.process_time()
        beliefs = step(beliefs)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)  # all threads of the process: the ring kernel's prange uses 2
    tracemalloc.start()
    beliefs = step(beliefs)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    true_index = [(t[0] * W + t[1]) * D + t[2] for t in truth]
    return {"big_map_1000_step_s": float(np.median(times[warmup:])), "big_map_1000_first_step_s": times[0],
            "big_map_1000_step_cpu_s": float(np.median(cpu[warmup:])),
            "big_map_1000_steps_s": [round(t, 3) for t in times],
            "big_map_1000_peak_mb": peak / 2**20,
            "big_map_1000_rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "big_map_1000_kept_states": int(np.mean([len(b.index) for b in beliefs])),
            "big_map_1000_truth_kept": int(sum(i in set(b.index.tolist()) for i, b in zip(true_index, beliefs))),
            "big_map_1000_tv_bound": float(max(b.bound for b in beliefs))}

def bench_guidance(rows: int, cols: int, repeats: int = 5) -> float:
    """Milliseconds of one information-guidance decision (massol.agent.guidance,
    one-step lookahead over the 6 unicycle moves, depth-3 set sensing) for one
    agent on a rows x cols x 8 map, with a belief concentrated on a few hundred states, conditioned
    on the slots of its last observation (docs/guidance.md)."""
    from massol.agent.guidance import guidance_policy
    from massol.core import motion
    from massol.core.grid import correlated_world
    from massol.sensors.sets import SetSensor

    rng = np.random.default_rng(3)
    world = correlated_world(rows, cols, 5, 1.5, rng)
    model = motion.MotionModel(rows, cols, "nonholonomic")
    policy = guidance_policy("information", model, SetSensor(world[None, None], 5, 0.6))
    belief = rng.random((1, 1, rows, cols, 8)) ** 16
    belief /= belief.sum()
    legal = np.ones((1, 1, model.n_moves), bool)
    seen = np.ones((1, 1, 10), bool)  # every slot of the last (depth-3) observation on the map
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        policy.choose(legal, np.full((1, 1), 0.5), belief, depth=3, seen=seen)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times[1:]))


def bench_classifier(n: int = 256) -> dict:
    from massol.vision.classifier import EfficientNetLite0Classifier
    from massol.vision.datasets import longmont_pair
    from massol.vision.imagery import cut_tiles

    tiles = cut_tiles(longmont_pair().satellite.rgb, 16, 16)
    images = list(tiles.reshape(-1, *tiles.shape[2:])[:n])
    ort = EfficientNetLite0Classifier()
    ort.classify(images[:32])  # export/load outside the timing
    t0 = time.perf_counter()
    ort.classify(images, batch_size=32)
    t_ort = (time.perf_counter() - t0) / len(images)
    torch_clf = EfficientNetLite0Classifier(runtime="torch")
    torch_clf.classify(images[:8])
    t0 = time.perf_counter()
    torch_clf.classify(images[:64], batch_size=32)
    t_torch = (time.perf_counter() - t0) / 64
    return {"classify_ms_per_image": 1e3 * t_ort, "classify_torch_ms_per_image": 1e3 * t_torch}


def bench_likelihood(repeats: int = 200) -> float:
    from massol.sensors import descriptor as dsc

    rng = np.random.default_rng(2)
    ref = rng.dirichlet(np.full(1000, 0.05), size=400)
    q = rng.dirichlet(np.full(1000, 0.05), size=1)
    dsc.likelihood(dsc.distances(q, ref), "inverse")
    t0 = time.perf_counter()
    for _ in range(repeats):
        dsc.likelihood(dsc.distances(q, ref), "inverse")
    return 1e3 * (time.perf_counter() - t0) / repeats


def bench_fly(steps: int = 400) -> dict:
    """Seconds for one 4-agent, ``steps``-step fly_longmont flight (frames rendered and classified).

    The sensor's fit on the map's own image (cached after its first run) is made before the timing;
    the load average and the process CPU time are reported beside the wall time (a shared machine).
    """
    import os
    from dataclasses import replace

    from massol.flight.config import load_fly
    from massol.flight.run import flight_sensor, fly, load_fly_data

    cfg = replace(load_fly("fly_longmont"), agents=(4,), runs=1, steps=steps)
    data = load_fly_data(cfg)
    data.classifier.classify([data.flight_rgb[:64, :64]])  # load the ONNX session outside the timing
    flight_sensor(cfg, data)  # the sensor fit (cached), outside the timing
    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    res = fly(cfg, data)
    return {"fly_s": time.perf_counter() - t0, "fly_cpu_s": time.process_time() - c0, "fly_load_average": load,
            "fly_error_m_late_median": res.rows[0]["error_m_late_median"]}


KEYS = ("filterpy_ratio", "big_map_step_s", "classify_ms_per_image", "guidance_ms", "likelihood_ms_20x20",
        "fig3_3_sweep_s", "ch5_sweep_s", "fly_s", "fig3_6_sweep_s", "big_map_1000_step_s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", required=True)
    ap.add_argument("--quick", action="store_true", help="100 runs instead of 1000 in the sweeps (not the reported numbers)")
    ap.add_argument("--only", nargs="+", choices=KEYS, metavar="KEY",
                    help=f"run only these measurements (any of {', '.join(KEYS)})")
    args = ap.parse_args(argv)
    runs = 100 if args.quick else None
    wanted = set(args.only or KEYS)
    out = {}
    probes = out["machine_probe_s"] = {"start": machine_probe()}
    print(f"machine_probe_s  {probes['start']:8.4f} s   (a fixed sort; a larger value is a slower spell of the machine)",
          flush=True)

    def probed(key):
        probes[key] = machine_probe()
        return f"; machine probe {probes[key]:.4f} s"
    if "filterpy_ratio" in wanted:
        probe = probed("filterpy_ratio")
        out.update(bench_filterpy())
        print(f"filterpy_ratio   {out['filterpy_ratio']:8.1f}x   (target >= 50; filterpy {out['filterpy_us_per_run_step']:.1f} us "
              f"vs massol {out['massol_us_per_run_step']:.2f} us per run-step, max |diff| {out['filterpy_max_abs_diff']:.1e}; "
              f"against predict then update: {out['filterpy_ratio_two_calls']:.1f}x, "
              f"{out['massol_two_calls_us_per_run_step']:.2f} us{probe})",
              flush=True)
    if "big_map_step_s" in wanted:
        out["big_map_step_s"] = bench_big_map()
        print(f"big_map_step_s   {out['big_map_step_s']:8.3f} s   (target <= 0.08; ratio {out['big_map_step_s'] / 0.08:.2f} of target)", flush=True)
    if "classify_ms_per_image" in wanted:
        try:
            out.update(bench_classifier())
            print(f"classify_ms_per_image {out['classify_ms_per_image']:6.1f} ms (target <= 15; eager PyTorch "
                  f"{out['classify_torch_ms_per_image']:.1f} ms, ratio {out['classify_torch_ms_per_image'] / out['classify_ms_per_image']:.1f}x; "
                  f"dissertation 300 ms, ratio {300 / out['classify_ms_per_image']:.0f}x)", flush=True)
        except ImportError as e:
            print(f"classify_ms_per_image skipped: {e} (install the vision extra)")
    if "guidance_ms" in wanted:
        out["guidance_ms_10x10"] = bench_guidance(10, 10)
        out["guidance_ms_200x200"] = bench_guidance(200, 200, repeats=3)
        print(f"guidance_ms_10x10 {out['guidance_ms_10x10']:8.2f} ms, guidance_ms_200x200 {out['guidance_ms_200x200']:8.1f} ms "
              f"(one information-guidance decision, one agent, depth-3 sensing)", flush=True)
    if "likelihood_ms_20x20" in wanted:
        out["likelihood_ms_20x20"] = bench_likelihood()
        print(f"likelihood_ms_20x20 {out['likelihood_ms_20x20']:6.3f} ms (one observation against 400 tiles)", flush=True)
    for key, name, target in (("fig3_3_sweep_s", "fig3_3", 8), ("ch5_sweep_s", "ch5_synthetic", 40)):
        if key in wanted:
            probe = probed(key)
            out[key] = bench_sweep(name, runs)
            print(f"{key:16s} {out[key]:8.1f} s   (target <= {target}; ratio {out[key] / target:.2f} of target{probe})",
                  flush=True)
    if "fly_s" in wanted:
        try:
            out.update(bench_fly())
            print(f"fly_s            {out['fly_s']:8.1f} s   (target <= 60; ratio {out['fly_s'] / 60:.2f} of target; "
                  f"process CPU {out['fly_cpu_s']:.1f} s, load average {out['fly_load_average']:.1f})", flush=True)
        except ImportError as e:
            print(f"fly_s skipped: {e} (install the vision extra)")
    if "fig3_6_sweep_s" in wanted:
        probe = probed("fig3_6_sweep_s")
        out["fig3_6_sweep_s"] = bench_sweep("fig3_6", runs)
        print(f"fig3_6_sweep_s   {out['fig3_6_sweep_s']:8.1f} s   (target <= 40; ratio {out['fig3_6_sweep_s'] / 40:.2f} of "
              f"target{probe})", flush=True)
    if "big_map_1000_step_s" in wanted:
        probe = probed("big_map_1000_step_s")
        big = bench_big_map_1000(size=200 if args.quick else 1000)
        out.update(big)
        print(f"big_map_1000_step_s {big['big_map_1000_step_s']:6.2f} s (target <= 1.5; sparse step, {big['big_map_1000_kept_states']} "
              f"states kept per agent, tracemalloc peak {big['big_map_1000_peak_mb']:.0f} MB, RSS peak "
              f"{big['big_map_1000_rss_peak_mb']:.0f} MB{', 200x200 under --quick' if args.quick else ''}; CPU "
              f"{big['big_map_1000_step_cpu_s']:.2f} s a step over all threads; steps {big['big_map_1000_steps_s']} s{probe})",
              flush=True)
    probes["end"] = machine_probe()
    out["quick"] = bool(args.quick)
    Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
