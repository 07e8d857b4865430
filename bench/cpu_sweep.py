"""CPU seconds of a whole sweep in this process (every point, ``--workers 1``), for before/after comparisons.

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=SRC python bench/cpu_sweep.py CONFIG [RUNS]

Runs every scenario point of ``configs/CONFIG.toml`` (``RUNS`` runs each, default the config's)
through ``massol.sim.harness.simulate_many(..., workers=1)`` and prints its ``time.process_time``,
which other processes on a shared machine disturb much less than the wall time of
``bench/run.py``'s sweeps.  Run it for two source trees alternately (PYTHONPATH) and compare.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from massol.sim.harness import simulate_many
    from massol.sim.scenario import load_sweep

    args = list(argv or sys.argv[1:])
    name = args[0]
    warnings.filterwarnings("ignore")
    sweep = load_sweep(ROOT / "configs" / f"{name}.toml", {"runs": int(args[1])} if len(args) > 1 else None)
    points = [s for _, s in sweep.points()]
    simulate_many([dataclasses.replace(points[-1], runs=4, steps=3)], workers=1)  # imports and caches
    c0 = time.process_time()
    simulate_many(points, workers=1)
    print(f"{name} {len(points)} points x {points[0].runs} runs: {time.process_time() - c0:.2f} CPU s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
