"""How well the descriptor likelihood's temperature carries across image pairs (docs/calibration.md).

    PYTHONPATH=src python tools/own_evidence.py --grid 10x10 --json docs/own_evidence.json

For every (map image -> in-flight image) pair of the Longmont data (WorldView-3 and WorldView-2,
multispectral and panchromatic) and each sensor, the calibration of each tile's images multiplied
together (as the filter multiplies them) at three temperatures:

* ``map``: fitted on the map's own rotated tiles (the exponential; eq. 5.2's 1 for the inverse),
  what massol did before (``sensing.tau_fit = "map"``);
* ``held-out``: each half of the map scored with the temperature fitted on the other half's
  in-flight images of the same pair (``sensing.tau_fit = "held-out"``);
* ``transfer``: fitted on every tile of *another* pair (the one named in ``fitted_on``) and applied
  here unchanged: the temperature a user calibrated on one sensor or season, flying another.

Nothing is fitted on the images it scores.  Maps are the cached semantic maps of
``massol.vision.datasets.longmont_image_map`` (classified on first use).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from massol.files import write_json
from massol.sensors import descriptor as dsc
from massol.sensors.descriptor_world import calibrate_temperature, spatial_folds
from massol.vision.datasets import longmont_image_map
from massol.vision.mapping import match_rows, score_queries

SENSORS = {  # name: (descriptor, distance, likelihood, matching)
    "dissertation (probs/euclidean/inverse)": ("probs", "euclidean", "inverse", "rotated"),
    "embedding/cosine/exponential/heading-aware": ("embedding", "cosine", "exponential", "heading-aware"),
    "embedding/cosine/inverse/heading-aware": ("embedding", "cosine", "inverse", "heading-aware"),
}
PAIRS = [  # (map image, in-flight image); the transfer source of each pair is listed beside it
    (("wv3_mul", "wv2_mul"), ("wv3_mul", "wv2_pan")),
    (("wv3_mul", "wv2_pan"), ("wv3_mul", "wv2_mul")),
    (("wv2_mul", "wv3_mul"), ("wv3_mul", "wv2_mul")),
    (("wv2_mul", "wv3_pan"), ("wv3_mul", "wv2_mul")),
    (("wv3_mul", "wv3_pan"), ("wv2_mul", "wv2_pan")),
    (("wv2_mul", "wv2_pan"), ("wv3_mul", "wv3_pan")),
]


def _pair_data(maps, pair, sensor):
    kind, metric, lik, mode = sensor
    m, q = maps[pair[0]], maps[pair[1]]
    qd, ref, truth, tile, per_tile = match_rows(m, [q], kind, mode)
    return m, dsc.distances(qd, ref, metric), truth, tile, per_tile


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", default="10x10")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows_n, cols_n = (int(x) for x in args.grid.split("x"))
    keys = sorted({k for pair in PAIRS for p in pair for k in p})
    maps = {k: longmont_image_map(k, rows_n, cols_n) for k in keys}
    out = []
    for name, sensor in SENSORS.items():
        kind, metric, lik, mode = sensor
        for pair, source in PAIRS:
            m, d, truth, tile, per_tile = _pair_data(maps, pair, sensor)
            folds = spatial_folds(m.rows, m.cols)[tile]
            held = np.empty(len(tile))
            for f in (0, 1):
                fit = folds != f
                held[folds == f] = dsc.fit_temperature(d[fit], truth[fit], lik, groups=tile[fit], per_tile=per_tile)
            _, ds, ts, gs, _ = _pair_data(maps, source, sensor)
            taus = {"map": 1.0 if lik == "inverse" else calibrate_temperature(m, kind, metric), "held-out": held,
                    "transfer": dsc.fit_temperature(ds, ts, lik, groups=gs, per_tile=per_tile)}
            for temperature, tau in taus.items():
                s = score_queries(d, truth, tile, lik, tau, per_tile)
                row = {"sensor": name, "map": pair[0], "flight": pair[1], "temperature": temperature,
                       "fitted_on": {"map": "the map's rotations" if lik == "exponential" else "none (eq. 5.2)",
                                     "held-out": "the other half, same pair",
                                     "transfer": f"{source[0]} -> {source[1]}"}[temperature],
                       "tau": [float(t) for t in np.unique(tau)], **s}
                out.append(row)
                print(f"{name:44s} {pair[0]}->{pair[1]} {temperature:8s} tau {row['tau'][0]:.4g}"
                      f"{'/' + format(row['tau'][-1], '.4g') if len(row['tau']) > 1 else '':8s} "
                      f"tile log score {s['tile_log_score']:6.2f} (uniform {s['uniform_bits']:.2f}) "
                      f"ECE {s['tile_calibration_error']:.3f} confident wrong {s['tile_confident_wrong']:.3f} | "
                      f"one image: {s['log_score']:.2f} bits, ECE {s['calibration_error']:.3f}, "
                      f"recall@1 {s['recall_at_1']:.2f}", flush=True)
    if args.json:
        write_json(Path(args.json), out)


if __name__ == "__main__":
    main()
