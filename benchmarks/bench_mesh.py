"""What `include_mesh` costs and how much of the scene its mesh is.

    python benchmarks/bench_mesh.py DATASET [--model models/vgiga-cvae/5 ...] [--scenes 10]
                                    [--repeats 5] [--threads 2] [--picture docs/images/mesh.png]

For each model, over the first --scenes scenes of DATASET (a `vgiga generate` folder, e.g.
fresh validation scenes: `--objects household/validation`):

- the detect time with and without the mesh (default parameters, interleaved so that
  background load hits both; p50 over scenes x repeats) and their ratio, wall clock and
  process CPU time (with --threads 1 the CPU time is the work, whatever the load; target
  <= 1.5);
- the coarse-to-fine occupancy grid the mesh is made of against the full evaluation at
  every voxel (`vgiga.inference.occupancy_grid(exact=True)`): voxels whose sign differs
  and the largest difference at the ends of the edges that cross the level (0: the mesh
  is the full evaluation's);
- the mesh's faces, and the occupancy IoU of "logit > the version's mesh level" at the
  voxel centres
  against the scene's stored occupancy samples (each sample labelled by the voxel it
  falls in; `scripts/occupancy_check.py` scores the head at the samples themselves).

`--picture` draws the first scene's mesh of the first model beside the occupied samples
(ground truth) and the TSDF's surface.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from vgiga.checkpoint import load_model_version
from vgiga.dataset import read_dataset
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.inference import R, crossing_error, occupancy_grid
from vgiga_proto import grid


def voxel_iou(logits: np.ndarray, points: np.ndarray, labels: np.ndarray,
              origin: np.ndarray, voxel: float) -> tuple[int, int]:
    """(intersection, union) of "logit > 0 at the sample's voxel" and the samples' labels."""
    idx = np.floor((points - origin) / voxel).astype(np.int64)
    inside = ((idx >= 0) & (idx < R)).all(axis=1)
    pred = np.zeros(len(points), bool)
    pred[inside] = logits[tuple(idx[inside].T)] > 0
    return int((pred & labels).sum()), int((pred | labels).sum())


def draw(path: Path, mesh, points: np.ndarray, tsdf: np.ndarray, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 4.4))
    size = R * grid.VOXEL_SIZE
    surface = grid.voxel_centers(np.argwhere(tsdf > 0.3), np.zeros(3), grid.VOXEL_SIZE)
    panels = [("TSDF input (voxels near the seen surface)", "scatter", surface),
              ("ground truth (occupied samples)", "scatter", points),
              (title, "mesh", mesh)]
    for i, (name, kind, data) in enumerate(panels):
        ax = fig.add_subplot(1, 3, i + 1, projection="3d")
        if kind == "scatter":
            ax.scatter(data[:, 0], data[:, 1], data[:, 2], s=0.6, c=data[:, 2],
                       cmap="viridis", vmin=0, vmax=0.12)
        elif data is not None:
            v = data.vertices
            ax.plot_trisurf(v[:, 0], v[:, 1], data.faces, v[:, 2], cmap="viridis",
                            vmin=0, vmax=0.12, linewidth=0)
        ax.set(xlim=(0, size), ylim=(0, size), zlim=(0, size / 2), title=name)
        ax.set_box_aspect((2, 2, 1))
        ax.view_init(elev=30, azim=-60)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--model", type=Path, action="append", default=None)
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--picture", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    models = args.model or [Path("models/vgiga-cvae/5")]
    a = read_dataset(args.dataset)
    n = min(args.scenes, len(a.scene_ids))
    origin = np.zeros(3)
    print(f"{args.dataset.name}: {n} scenes, {args.repeats} repeats, {args.threads} threads, "
          f"load average {Path('/proc/loadavg').read_text().split()[0]}")
    for mi, model_dir in enumerate(models):
        version = load_model_version(model_dir)
        det = version.detector
        level = version.checkpoint_config.inference.mesh_logit_level
        plain, meshed, faces = [], [], []
        cpu: dict[bool, list[float]] = {False: [], True: []}
        sign_diff = 0
        cross = 0.0
        inter = union = 0
        for s in range(n):
            vol = TsdfVolume(a.tsdf[s].astype(np.float32), (0.0, 0.0, 0.0), grid.VOXEL_SIZE)
            with_mesh = DetectParams(include_mesh=True, seed=0)
            without = DetectParams(include_mesh=False, seed=0)
            det.detect(vol, without)  # warm
            for r in range(args.repeats):
                order = (without, with_mesh) if r % 2 == 0 else (with_mesh, without)
                for p in order:
                    t0, c0 = time.perf_counter(), time.process_time()
                    res = det.detect(vol, p)
                    (meshed if p.include_mesh else plain).append(time.perf_counter() - t0)
                    cpu[p.include_mesh].append(time.process_time() - c0)
                    if p.include_mesh and r == 0:
                        faces.append(0 if res.mesh is None else len(res.mesh.faces))
                        mesh = res.mesh
            with torch.inference_mode():
                planes = version.model.encode(torch.from_numpy(vol.values)[None])[:, 0]
            fast = occupancy_grid(version.model, planes, level=level)
            exact = occupancy_grid(version.model, planes, exact=True, level=level)
            sign_diff += int(((fast > 0) != (exact > 0)).sum())
            cross = max(cross, crossing_error(fast, exact))
            i, u = voxel_iou(exact, a.occ_points[s].astype(np.float64), a.occ_labels[s],
                             origin, grid.VOXEL_SIZE)
            inter, union = inter + i, union + u
            if mi == 0 and s == 0 and args.picture is not None:
                draw(args.picture, mesh, a.occ_points[s][a.occ_labels[s]].astype(np.float64),
                     a.tsdf[s].astype(np.float32),
                     f"{model_dir.parent.name}/{model_dir.name} mesh "
                     f"({0 if mesh is None else len(mesh.faces)} faces)")
        p0, p1 = statistics.median(plain) * 1e3, statistics.median(meshed) * 1e3
        c0, c1 = (statistics.median(cpu[False]) * 1e3, statistics.median(cpu[True]) * 1e3)
        print(f"{model_dir.parent.name}/{model_dir.name}: detect p50 {p0:.1f} ms, with mesh "
              f"{p1:.1f} ms, ratio {p1 / p0:.2f}; CPU time p50 {c0:.1f} / {c1:.1f} ms, ratio "
              f"{c1 / c0:.2f} (target <= 1.5); mesh level p "
              f"{1 / (1 + np.exp(-level)):.3f}; faces median "
              f"{statistics.median(faces):.0f}; coarse-to-fine vs full grid: "
              f"{sign_diff} voxel signs differ of {n * R ** 3}, crossing ends max |diff| "
              f"{cross:.1e}; voxel IoU at the level {inter / max(union, 1):.3f}")
    if args.picture is not None:
        print(f"picture: {args.picture}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
