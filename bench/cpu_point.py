"""CPU seconds of one scenario point's chunk, in this process (for before/after comparisons on a busy machine).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=SRC python bench/cpu_point.py CONFIG RUNS AGENTS STEPS

Runs the last point of ``configs/CONFIG.toml`` with ``AGENTS`` agents, ``RUNS`` runs (one chunk
when RUNS is ``default_chunk``'s size) and ``STEPS`` steps through
``massol.sim.harness.simulate_many(..., workers=1)`` and prints its ``time.process_time``: CPU
time is much less disturbed than wall time by other processes on the machine.  Run it for two
source trees alternately (PYTHONPATH) and compare.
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

    name, runs, agents, steps = (argv or sys.argv[1:])[:4]
    warnings.filterwarnings("ignore")
    sweep = load_sweep(ROOT / "configs" / f"{name}.toml", {"runs": int(runs)})
    sc = [dataclasses.replace(s, steps=int(steps)) for _, s in sweep.points() if s.agents == int(agents)][-1]
    simulate_many([dataclasses.replace(sc, runs=4, steps=3)], workers=1)  # imports and caches outside the timing
    import resource

    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    c0 = time.process_time()
    simulate_many([sc], workers=1)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    print(f"{name} agents={agents} runs={runs} steps={steps}: {time.process_time() - c0:.3f} CPU s, {faults} page faults")
    return 0


if __name__ == "__main__":
    sys.exit(main())
