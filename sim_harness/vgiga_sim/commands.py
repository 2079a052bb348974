"""Subcommands of the simulation harness (argparse only; handlers imported when run).

Other harness commands (data generation, evaluation) register here too: add a call to
`add` in `register`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable


def register(add: Callable[..., argparse.ArgumentParser]) -> None:
    """Declare the subcommands through `add` (vgiga_cli.app.add_command)."""
    p = add(
        "scene", handler="vgiga_sim.scene_cmd:scene_command", extra="sim",
        help="build a pile or packed clutter scene; write its spec, TSDF and a picture",
        description="Build a clutter scene in PyBullet and write DIR/scene.json (the spec "
                    "it can be rebuilt from), DIR/tsdf.npy (float32 (40, 40, 40), the wire "
                    "encoding the service takes: (tsdf + 1) / 2, 0 = unobserved) and "
                    "DIR/scene.png. Same seed, same scene.",
    )
    p.add_argument("--kind", default="pile", help="scene kind: pile or packed")
    p.add_argument("--objects", default=None,
                   help="object set: household/test (the default), household/validation, "
                        "household/train, blocks (the procedural test set of the kind), "
                        "blocks/train, a registered name (pile/test, household/pile/test, "
                        "boxes, primitives, ...) or a folder of .urdf/.obj files")
    p.add_argument("--seed", type=int, default=0, help="seed of everything in the scene")
    p.add_argument("--count", type=int, default=5, help="objects requested")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--noise", default="none", help="depth noise: none, dex, trans or norm")
    p.add_argument("--views", default="side",
                   help="'side' (GIGA's single evaluation side view) or 'circle:N' "
                        "(VGN's N views on a circle)")
    p.add_argument("--from-spec", default=None, metavar="SCENE_JSON",
                   help="rebuild this scene spec instead of generating one")


    # Data generation (datagen_runner.py, datagen_clean.py).
    p = add(
        "generate", handler="vgiga_sim.datagen_runner:generate_command", extra="sim",
        help="make a self-supervised grasp dataset (every yaw of every grasp point labelled)",
        description="Make pile or packed scenes, sample grasp points on their 6-view point "
                    "cloud, try 6 distinct yaws at each with the simulated hand and write "
                    "OUT/scenes/*.npz (+ spec .json) and OUT/manifest.json in the format of "
                    "docs/dataset_format.md. Same command, same dataset, whatever --workers.",
    )
    p.add_argument("--scene", default="pile", help="scene kind: pile or packed")
    p.add_argument("--objects", default=None,
                   help="object set name (household/train for the household objects; "
                        "docs/objects.md) or a folder of .urdf/.obj files (default: "
                        "blocks/train, the kind's procedural train set)")
    p.add_argument("--grasps", type=int, required=True,
                   help="grasp points to label in all (rounded up to whole scenes)")
    p.add_argument("--grasps-per-scene", type=int, default=120, help="grasp points per scene")
    p.add_argument("--workers", type=int, default=1, help="worker processes (or Ray actors)")
    p.add_argument("--out", required=True, help="dataset folder")
    p.add_argument("--noise", default="dex",
                   help="depth noise of the stored side-view TSDF: dex, trans, norm or none")
    p.add_argument("--seed", type=int, default=0, help="master seed of every scene")
    p.add_argument("--view", default="side", choices=["side", "random", "multi"],
                   help="camera of the stored observation: side (the evaluation side view, "
                        "default), random (one camera on the cap above the workspace) or "
                        "multi (three cap views fused); see docs/dataset_format.md")
    p.add_argument("--occ-points", type=int, default=20000,
                   help="occupancy samples stored per scene")
    p.add_argument("--resume", action="store_true",
                   help="continue the dataset in --out: skip finished scenes, redo the rest")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="spread scenes over the Ray cluster at ADDRESS ('auto' for the "
                        "running one, 'local' for a private local instance); needs [ray]")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p = add(
        "balance", handler="vgiga_sim.datagen_clean:balance_command", extra="sim",
        help="clean and balance a generated dataset (writes selections, deletes nothing)",
        description="GIGA's cleaning and balancing as selections: DATASET/splits/clean.json "
                    "(grasp points with x, y, z in [0.02, 0.28] m) and splits/balanced.json "
                    "(as many negatives as positives, seeded). Scene files are not touched.",
    )
    p.add_argument("dataset", help="dataset folder written by vgiga generate")
    p.add_argument("--seed", type=int, default=0, help="seed of the balancing draw")

    # Clutter-removal benchmark and diversity measurement (evaluate_cli.py).
    from vgiga_sim import evaluate_cli

    p = add(
        "evaluate", handler="vgiga_sim.evaluate_cli:evaluate_command", extra="sim",
        help="clutter-removal benchmark (GSR, DR) of one or more models on a running server",
        description="GIGA's clutter-removal protocol against a server, through the client: "
                    "per round 5 objects from a seed of (seed, round), identical for every "
                    "--model; single noisy side view; the top grasp executed; a round ends "
                    "after 2 failures in a row or when no grasp comes back. Writes "
                    "OUT/rounds/<model>/<seed>-<round>.json (rerun = resume), grasps.jsonl, "
                    "rounds.csv, summary.json (GSR/DR mean ± std over seeds), table.md, "
                    "report.md and PNGs.",
    )
    evaluate_cli.add_evaluate_arguments(p)
    p = add(
        "diversity", handler="vgiga_sim.evaluate_cli:diversity_command", extra="sim",
        help="grasp diversity of models against dense simulated ground truth",
        description="On fixed test scenes, build ground-truth successful grasps by dense "
                    "sampling in the simulator, then report per model the coverage (2 cm, "
                    "30°, flip-symmetric), precision@k (simulated), distinct grasps after "
                    "pose NMS (3 cm, 30°), rotation spread at a centre, a success-coverage "
                    "curve and a temperature sweep. Writes OUT/diversity.json and report.md.",
    )
    evaluate_cli.add_diversity_arguments(p)

    # The main job (demo.py): server on the shipped default model + a short evaluation.
    p = add(
        "demo", handler="vgiga_sim.demo:demo_command", extra="sim",
        help="the main job: serve the shipped default model and run a short clutter-removal "
             "evaluation (pile and packed) against it through the API",
        description="Start `vgiga serve` on the model repository (default: the repository's "
                    "shipped models/), wait until it is ready, run a short clutter-removal "
                    "evaluation of its default model per scene kind through the client, "
                    "print GSR/DR and where the reports are, then stop the server.",
    )
    p.add_argument("--models", default=None,
                   help="model repository (default: $VGIGA_MODELS, else the shipped models/)")
    p.add_argument("--out", default="runs/demo", help="output folder (reports, server log)")
    p.add_argument("--scenes", nargs="+", default=["pile", "packed"], choices=["pile", "packed"],
                   help="scene kinds")
    p.add_argument("--rounds", type=int, default=3, help="rounds per seed and scene kind")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="evaluation seeds")
    p.add_argument("--workers", type=int, default=2, help="simulation worker processes")
    evaluate_cli.add_objects_argument(p)
    evaluate_cli.add_observation_arguments(p)
    p.add_argument("--grpc", action="store_true", help="talk to the server over gRPC")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
