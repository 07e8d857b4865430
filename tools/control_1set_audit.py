"""What the 1-set control's distance error measures (docs/calibration.md, issue 9's second target).

    PYTHONPATH=src python tools/control_1set_audit.py --seed 1 --runs 200 --json out.json

For `control_1set` (section 3.6.2: one set, a 30x30 map, agents walking in its inner 10x10) at each
agent count, the simulator's own row (distance error, log score, calibration) beside three numbers
computed here from each run's belief trace (`massol.sim.harness.trace`, the same streams as
`massol simulate`):

* ``blind_guess_distance``: the distance error of a tile drawn uniformly from the map, in
  expectation (normalised by the map's diagonal, as ``distance_error`` is): what a point estimate
  that knows nothing scores against these true positions.
* ``map_edge_tiles``: how far the MAP tile lies from the map's nearest edge, in tiles (mean over
  agent-steps).
* ``model_marginal_gap``: for one agent only, the largest absolute difference between its belief
  and the filter's own motion model run from a uniform start with nothing observed
  (``u T^t``): 0 up to rounding means the lone agent's belief is exactly the model's prior marginal.

With ``--whole-map`` the same control is run with the agents walking the whole 30x30 map
(``world.inner = [30, 30]``): there the truth is exactly the filters' model (a uniform start and the
free walk on the whole map), so whatever cooperation gains in log score while staying calibrated is
information the ranges really carry, not an artefact of the inner box.

Nothing is fitted or chosen here; it only reads the scenario as shipped (and that one override).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from massol.app.experiments import load_scenario
from massol.core.filter import uniform_belief
from massol.core.motion import MotionModel, predict
from massol.files import write_json
from massol.sim.harness import simulate, trace
from massol.sim.tasks import task_of

SIM_KEYS = ("distance_error", "log_score", "confident_wrong", "calibration_error")


def trace_numbers(sc, runs: int) -> dict[str, float]:
    """Blind-guess distance, MAP's distance from the map edge and (one agent) the gap to the model's
    prior marginal, each a mean (the gap a max) over ``runs`` runs' agent-steps."""
    H, W = sc.rows, sc.cols
    rr, cc = np.divmod(np.arange(H * W), W)
    diagonal = math.hypot(H - 1, W - 1)
    edge = np.minimum(np.minimum(rr, H - 1 - rr), np.minimum(cc, W - 1 - cc))
    world = task_of(sc).prepare(sc)
    blind, edge_of_map, gap = [], [], 0.0
    marginal = None
    if sc.agents == 1:
        model = MotionModel(H, W, "free")
        marginal, b = [], uniform_belief(model.shape)
        for _ in range(sc.steps):
            b = predict(b, model)
            marginal.append(b[..., 0].reshape(-1))
        marginal = np.stack(marginal)  # (steps, H * W)
    for run in range(runs):
        t = trace(sc, run, context=world)
        belief = t["belief"].reshape(sc.steps, sc.agents, H * W)
        pos = t["position"]  # (steps, agents, 2)
        dist = np.hypot(rr - pos[..., :1], cc - pos[..., 1:]) / diagonal  # (steps, agents, tiles)
        blind.append(dist.mean())
        edge_of_map.append(edge[belief.argmax(-1)].mean())
        if marginal is not None:
            gap = max(gap, float(np.abs(belief[:, 0] - marginal).max()))
    out = {"blind_guess_distance": float(np.mean(blind)),
           "blind_guess_distance_se": float(np.std(blind, ddof=1) / math.sqrt(runs)),
           "map_edge_tiles": float(np.mean(edge_of_map)),
           "map_edge_tiles_se": float(np.std(edge_of_map, ddof=1) / math.sqrt(runs))}
    if marginal is not None:
        out["model_marginal_gap"] = gap
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--agents", default="1,2,3,4")
    ap.add_argument("--whole-map", action="store_true",
                    help="agents walk the whole map (world.inner = [30, 30]): the truth is the filters' model")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    overrides = {"runs": args.runs, "seed": args.seed}
    if args.whole_map:
        overrides["world.inner"] = [30, 30]
    sweep = load_scenario("control_1set", overrides)
    rows = []
    uniform = math.log2(sweep.base.rows * sweep.base.cols)
    where = "agents on the whole map" if args.whole_map else "agents in the inner 10x10"
    print(f"control_1set ({where}), seed {args.seed}, {args.runs} runs x {sweep.base.steps} steps; uniform belief "
          f"{uniform:.3f} bits")
    print("| agents | distance error (MAP) | blind guess | MAP's distance from the map edge (tiles) | "
          "log score (bits) | confident wrong | calibration error |")
    print("|---|---|---|---|---|---|---|")
    for k in (int(a) for a in args.agents.split(",")):
        sc = replace(sweep.base, agents=k)
        t0 = time.perf_counter()
        s = simulate(sc).summary()
        row = {"agents": k, "runs": args.runs, "seed": args.seed, "uniform_log_score": uniform}
        row.update({key: s[key] for key in SIM_KEYS})
        row.update({key + "_se": s[key + "_se"] for key in SIM_KEYS})
        row.update(trace_numbers(sc, args.runs))
        row["elapsed_s"] = time.perf_counter() - t0
        rows.append(row)
        print(f"| {k} | {row['distance_error']:.4f} ± {row['distance_error_se']:.4f} | "
              f"{row['blind_guess_distance']:.4f} ± {row['blind_guess_distance_se']:.4f} | "
              f"{row['map_edge_tiles']:.2f} ± {row['map_edge_tiles_se']:.2f} | "
              f"{row['log_score']:.3f} ± {row['log_score_se']:.3f} | {row['confident_wrong']:.4f} | "
              f"{row['calibration_error']:.4f} |"
              + (f" (1 agent: belief - u T^t at most {row['model_marginal_gap']:.1e})" if k == 1 else ""),
              flush=True)
        if args.json:
            write_json(args.json, {"scenario": "control_1set", "whole_map": args.whole_map, "rows": rows})


if __name__ == "__main__":
    main()
