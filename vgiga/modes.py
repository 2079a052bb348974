"""Do the samples at one centre cover its successful grasp modes? (multi-label data)

For every grasp point with at least one successful yaw, n samples are drawn at its
exact position; a sample is 'good' when its predicted quality is >= min_quality (0.5;
0 measures where the samples go, whatever the quality head says). Reported:

- coverage: share of the successful yaws that some good sample lies within `tol_deg` of
  (modulo the gripper flip), averaged over points (1.0 = every mode found);
- precision: share of good samples that lie within `tol_deg` of a successful yaw;
- good: mean number of distinct good samples per point (after de-duplication at
  `tol_deg`).

    python -m vgiga.modes --dataset DIR --model RUN_OR_VERSION_DIR [...] [--samples 32]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from vgiga.dataset import SceneArrays, read_dataset, split_rows
from vgiga.models import GraspModel
from vgiga.networks import sample_planes
from vgiga.rotations import symmetric_angle_np
from vgiga_proto import grid


def mode_coverage(model: GraspModel, arrays: SceneArrays, rows: np.ndarray,
                  num_samples: int = 32, temperature: float = 1.0, tol_deg: float = 15.0,
                  seed: int = 0, min_quality: float = 0.5) -> dict[str, float]:
    """The three figures above over grasp points `rows` with a successful yaw."""
    tol = np.deg2rad(tol_deg)
    rows = np.asarray([r for r in rows if arrays.yaw_success[r].any()])
    cover, prec, good_n = [], [], []
    gen = torch.Generator().manual_seed(seed)
    model.eval()
    with torch.inference_mode():
        for s in np.unique(arrays.grasp_scene[rows]):
            rs = rows[arrays.grasp_scene[rows] == s]
            planes = model.encode(torch.from_numpy(arrays.tsdf[s].astype(np.float32))[None])
            pts = torch.from_numpy(grid.world_to_normalized(arrays.pos[rs]).astype(np.float32))
            feats = sample_planes(planes, pts[None])[0]
            out = model.sample_grasps(pts, feats, num_samples, temperature, gen)
            q, rot = out.quality.numpy(), out.rotation.numpy()
            for i, r in enumerate(rs):
                modes = arrays.yaw_quat[r][arrays.yaw_success[r]]
                good = rot[i][q[i] >= min_quality]
                if len(good) == 0:
                    cover.append(0.0)
                    good_n.append(0)
                    continue
                ang = symmetric_angle_np(good[:, None], modes[None])  # (good, modes)
                cover.append(float((ang.min(0) < tol).mean()))
                prec.append(float((ang.min(1) < tol).mean()))
                distinct: list[np.ndarray] = []
                for g in good:
                    if all(symmetric_angle_np(g, d) >= tol for d in distinct):
                        distinct.append(g)
                good_n.append(len(distinct))
    return {"points": len(rows), "coverage": float(np.mean(cover)),
            "precision": float(np.mean(prec)) if prec else 0.0,
            "good": float(np.mean(good_n))}


def main(argv: list[str] | None = None) -> int:
    from vgiga.checkpoint import load_model_version

    ap = argparse.ArgumentParser(description="mode coverage of grasp samples")
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--model", type=Path, nargs="+", required=True,
                    help="model version directories (or run directories: their best/)")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--split", choices=("val", "all"), default="val")
    ap.add_argument("--val-fraction", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-quality", type=float, default=0.5)
    args = ap.parse_args(argv)
    arrays = read_dataset(args.dataset)
    train_rows, val_rows = split_rows(arrays, args.val_fraction, args.seed)
    rows = val_rows if args.split == "val" else np.concatenate([train_rows, val_rows])
    for path in args.model:
        vdir = path / "best" if (path / "best").is_dir() else path
        m = load_model_version(vdir)
        res = mode_coverage(m.model, arrays, rows, args.samples, args.temperature,
                            min_quality=args.min_quality)
        res["chance_precision"] = float(np.mean(
            [arrays.yaw_success[r].mean() for r in rows if arrays.yaw_success[r].any()]))
        print(json.dumps({"model": str(path), "registry": m.config["model"],
                          "prior": m.config["model_config"].get("prior"), **res}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
