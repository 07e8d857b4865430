"""Train the land-cover classifier and judge it (reproducible: seeded, CPU, about a minute).

    PYTHONPATH=src python tools/train_landcover.py --out src/massol/data/landcover/landcover.npz \
        --report docs/landcover_eval.json

Training data: the west 70 % of WorldView-3 Longmont (labels from calibrated VNIR + SWIR) and the
north half of the dgsamples bayou chip (NIR ratio labels), at pixel-size factors 1, 2, 4, 8.
Every score in the report is on data the network never trained on (see massol.app.landcover).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="src/massol/data/landcover/landcover.npz")
    ap.add_argument("--report", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--evaluate", help="skip training: judge these weights (.npz)")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from massol.app import landcover as lc
    from massol.vision.landcover import LandcoverClassifier

    t0 = time.perf_counter()
    wv3, bayou = lc.longmont_scene("wv3_mul"), lc.bayou_scene()
    if args.evaluate:
        from massol.vision.landcover import load_params

        params, X = load_params(args.evaluate), np.zeros((0,))
        return _evaluate(args, wv3, bayou, params, X)
    parts = [lc.examples(wv3, seed=args.seed), lc.examples(bayou, scales=(1, 2), offsets=4, augment=2, seed=args.seed + 1)]
    X = np.concatenate([p[0] for p in parts])
    Y = np.concatenate([p[1] for p in parts])
    print(f"{len(X)} training patches, class shares {np.round(Y.mean(axis=0), 3).tolist()}")
    params = lc.train_mlp(X, Y, hidden=args.hidden, steps=args.steps, seed=args.seed)
    print(f"trained in {time.perf_counter() - t0:.1f} s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez_compressed(tmp, **params)
    os.replace(tmp, out)
    _evaluate(args, wv3, bayou, params, X)


def _evaluate(args, wv3, bayou, params, X) -> None:
    from massol.app import landcover as lc
    from massol.vision.landcover import LandcoverClassifier

    clf = LandcoverClassifier(params=params)
    wv2 = lc.longmont_scene("wv2_mul")
    report = {"training_patches": int(len(X)), "seed": args.seed, "tiles": [], "patches": []}
    for scene, sizes in ((wv3, (25, 50, 84)), (wv2, (15, 30, 50)), (bayou, (8, 12, 16))):
        for t in sizes:
            report["tiles"].append(lc.tile_scores(scene, t, clf))
    for scene in (wv3, wv2, bayou):
        report["patches"].append(lc.patch_confusion(scene, clf))
    try:
        report["polygons"] = lc.polygon_confusion(clf)
    except Exception as e:  # noqa: BLE001 - the Landsat scene is optional (massol data --fetch)
        report["polygons"] = {"error": str(e)}
    for row in report["tiles"]:
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()})
    for row in report["patches"]:
        print(row["scene"], "accuracy", round(row["accuracy"], 3), {k: v and round(v, 2) for k, v in row["recall"].items()})
    print(json.dumps(report["polygons"])[:2000])
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
