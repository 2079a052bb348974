"""`vgiga scene`: generate (or rebuild) a scene, fuse its TSDF, write spec, grid, picture."""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import numpy as np

from vgiga_sim.camera import (
    CameraIntrinsic,
    camera_on_sphere,
    eval_circle_views,
    eval_side_view,
    render,
)
from vgiga_sim.files import atomic_write, not_a_folder
from vgiga_sim.noise import apply_noise
from vgiga_sim.scenes import SceneSpec, build_scene, generate_scene
from vgiga_sim.transform import Transform
from vgiga_sim.tsdf import observe
from vgiga_sim.world import World

PICTURE_VIEW = camera_on_sphere(np.array([0.15, 0.15, 0.05]), 0.42, np.pi / 4, -np.pi / 2)


def parse_views(text: str) -> list[Transform]:
    """'side' or 'circle:N' to camera extrinsics."""
    if text == "side":
        return [eval_side_view()]
    if text.startswith("circle:"):
        n = text.split(":", 1)[1]
        if n.isdigit() and int(n) >= 1:
            return eval_circle_views(int(n))
    raise ValueError(f"--views must be 'side' or 'circle:N' with N >= 1, got {text!r}")


def save_picture(path: Path, rgb: np.ndarray) -> None:
    """Write an RGB image (H, W, 3) uint8 as PNG (temporary name, then rename)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    plt.imsave(buf, rgb, format="png")
    atomic_write(path, buf.getvalue())


def scene_command(args: argparse.Namespace) -> int:
    try:
        views = parse_views(args.views)
        apply_noise(np.zeros((1, 1), np.float32), args.noise, np.random.default_rng(0))
        spec_in = SceneSpec.load(args.from_spec) if args.from_spec else None
        if args.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {args.seed}")
        out = Path(args.out)
        if (blocked := not_a_folder(out)) is not None:
            raise ValueError(blocked)
        out.mkdir(parents=True, exist_ok=True)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    timings = {}
    with World(args.seed) as world:
        t0 = time.perf_counter()
        try:
            if spec_in is not None:
                build_scene(world, spec_in)
                spec = spec_in
            else:
                spec = generate_scene(world, args.kind, args.count, args.seed, args.objects)
        except (KeyError, ValueError, RuntimeError) as exc:
            print(f"error: {exc.args[0] if exc.args else exc}", file=sys.stderr)
            return 2
        timings["build"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        (volume,), _ = observe(world.client, views, noise=args.noise,
                               rng=np.random.default_rng(args.seed))
        values = volume.get_grid()
        timings["render+fuse"] = time.perf_counter() - t0
        _, rgb = render(world.client, CameraIntrinsic(), PICTURE_VIEW, rgb=True)
    spec.save(out / "scene.json")
    buf = io.BytesIO()
    np.save(buf, values.astype(np.float32))
    atomic_write(out / "tsdf.npy", buf.getvalue())
    save_picture(out / "scene.png", rgb)
    print(f"{spec.kind} scene, seed {spec.seed}, object set {spec.object_set}: "
          f"{len(spec.objects)} objects ({spec.requested} requested)")
    print(f"build {timings['build'] * 1e3:.0f} ms, render+fuse {len(views)} view(s) "
          f"{timings['render+fuse'] * 1e3:.0f} ms; "
          f"{int((values > 0).sum())} observed voxels")
    print(f"wrote {out / 'scene.json'}, {out / 'tsdf.npy'}, {out / 'scene.png'}")
    return 0
