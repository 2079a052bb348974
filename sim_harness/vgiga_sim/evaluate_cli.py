"""Arguments and handlers of `vgiga evaluate` and `vgiga diversity`.

Argparse only at import time (the CLI builds every parser on each call); the benchmark
modules are imported when a handler runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

# Run seeds of the clutter-removal benchmark (docs/objects.md, "Honest selection").
# Every choice (checkpoint, epoch, operating point, calibration) is made with
# `--split validation`: the validation objects on VALIDATION_SEEDS. `--split test` (the test
# objects on the reserved TEST_SEEDS) reports each shipped model once. Without --split: the
# household test objects on DEVELOPMENT_SEEDS, for day-to-day runs.
DEVELOPMENT_SEEDS = (0, 1, 2, 3, 4)
VALIDATION_SEEDS = (500, 501, 502, 503, 504)
TEST_SEEDS = (900, 901, 902, 903, 904)
SPLIT_SEEDS = {"validation": VALIDATION_SEEDS, "test": TEST_SEEDS}


def split_selection(split: str | None, objects: str | None, seeds: list[int] | None
                    ) -> tuple[str | None, list[int]]:
    """(object set, run seeds) of `vgiga evaluate`: explicit ones win, then --split's
    (household/<split> objects, its seeds), then the household test objects on the
    development seeds (object set None: the scene kind's default)."""
    if split is not None and split not in SPLIT_SEEDS:
        raise ValueError(f"--split must be one of {', '.join(sorted(SPLIT_SEEDS))}, "
                         f"got {split!r}")
    if seeds is None:
        seeds = list(SPLIT_SEEDS.get(split or "", DEVELOPMENT_SEEDS))
    if objects is None and split is not None:
        objects = f"household/{split}"
    return objects, list(seeds)


def add_objects_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objects", default=None, metavar="SET",
                   help="object set; unset = the household test objects of the scene kind "
                        "(household/test; blocks = the procedural set, e.g. pile/test)")


def add_observation_arguments(p: argparse.ArgumentParser) -> None:
    """What the server is sent: from which cameras, as a TSDF or as depth images."""
    p.add_argument("--view", default="side", choices=["side", "random", "multi"],
                   help="observation cameras: side (the training side view, default), random "
                        "(one camera on the cap above the workspace, a new one per "
                        "observation) or multi (three cap cameras fused); docs/simulation.md")
    p.add_argument("--input", default="tsdf", choices=["tsdf", "depth"],
                   help="send the harness's fused TSDF (default) or the depth images, so "
                        "that the server's fusion is what is measured")


def _add_server_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", default=None,
                   help="server address: http://HOST:PORT for REST, HOST:PORT with --grpc")
    p.add_argument("--grpc", action="store_true", help="talk gRPC instead of REST")
    p.add_argument("--scene", default="pile", choices=["pile", "packed"], help="scene kind")
    add_objects_argument(p)
    p.add_argument("--model", action="append", default=[], metavar="NAME[:VERSION]",
                   help="model to evaluate; repeat for several; none = the server's "
                        "default model, latest version")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--noise", default="dex", help="depth noise: dex, trans, norm or none")
    p.add_argument("--num-objects", type=int, default=5, help="objects per scene")
    p.add_argument("--num-samples", type=int, default=None,
                   help="latent samples per grasp centre; unset = the server's default")
    p.add_argument("--temperature", type=float, default=None,
                   help="latent sampling temperature; unset = the server's default")
    p.add_argument("--retry-budget", type=float, default=60.0, metavar="S",
                   help="seconds to keep retrying a request while the server is down")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_evaluate_arguments(p: argparse.ArgumentParser) -> None:
    _add_server_arguments(p)
    p.add_argument("--min-quality", type=float, default=0.5,
                   help="drop grasps below this predicted quality; the top-ranked grasp is "
                        "executed, so 0.5 is GIGA's --force --best protocol (the best grasp "
                        ">= 0.9, else the best >= 0.5); a round ends when none is left")
    p.add_argument("--rounds", type=int, default=100, help="rounds per seed")
    add_observation_arguments(p)
    p.add_argument("--split", default=None, choices=sorted(SPLIT_SEEDS),
                   help="validation: the household validation objects on the validation "
                        f"seeds {list(VALIDATION_SEEDS)} (make every choice here); test: the "
                        f"test objects on the reserved seeds {list(TEST_SEEDS)} (report a "
                        "shipped model once); --objects / --seeds still override")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="run seeds; unset = those of --split, without it "
                        f"{list(DEVELOPMENT_SEEDS)}")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes, each with its own simulator and client")
    p.add_argument("--max-grasps", type=int, default=None,
                   help="grasps the server returns per request; unset = the server's default")
    p.add_argument("--figure-steps", type=int, default=3,
                   help="steps of the first round to draw with their grasps (0 = none)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run rounds on the Ray cluster at ADDRESS ('auto' for the running one, "
                        "'local' for a private local instance), --workers actors; needs [ray] "
                        "and a --server every node can reach")
    p.add_argument("--report-only", action="store_true",
                   help="rebuild summary, table and report from DIR without a server")
    p.add_argument("--merge", nargs="+", default=[], metavar="OTHER_DIR",
                   help="also put these runs (e.g. the other scene kind) in Table I")


def add_diversity_arguments(p: argparse.ArgumentParser) -> None:
    _add_server_arguments(p)
    p.add_argument("--min-quality", type=float, default=None,
                   help="drop grasps below this predicted quality; unset = the server's default")
    p.add_argument("--scenes", type=int, default=5, help="test scenes")
    p.add_argument("--scene-seed", type=int, default=1000, help="seed of the test scenes")
    p.add_argument("--detect-seed", type=int, default=0,
                   help="offset of the detect requests' seeds (0: the published figures' "
                        "seeds); rerun with 1, 2, ... for the spread over seeds")
    p.add_argument("--gt-points", type=int, default=240,
                   help="grasp points sampled per scene for the ground truth (x 6 yaws)")
    p.add_argument("--max-grasps", type=int, default=64, help="grasps requested per scene")
    p.add_argument("--top-k", type=int, default=5, help="k of precision@k")
    p.add_argument("--temperatures", type=float, nargs="*", default=[0.0, 0.5, 1.0, 1.5, 2.0],
                   help="temperature sweep for the trade-off plot (none: no sweep)")


def _common(args: argparse.Namespace) -> dict:
    d = {"server": args.server or "", "out": args.out, "transport": "grpc" if args.grpc else "rest",
         "scene": args.scene, "object_set": args.objects, "models": args.model,
         "noise": args.noise, "num_objects": args.num_objects, "num_samples": args.num_samples,
         "min_quality": args.min_quality, "temperature": args.temperature,
         "max_grasps": args.max_grasps, "retry_budget_s": args.retry_budget,
         "progress": not args.no_progress}
    return d


def _main(make_config: Callable[[], Any], run: Callable[[Any], Any],
          describe: Callable[[Any], str], outputs: str) -> int:
    """Config errors exit 2, a run that cannot finish exits 1 (its message says why)."""
    from vgiga_client import VgigaError
    from vgiga_sim.evaluate import EvaluationError
    from vgiga_sim.files import not_a_folder

    try:
        cfg = make_config()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if (blocked := not_a_folder(Path(cfg.out))) is not None:
        print(f"error: {blocked}", file=sys.stderr)
        return 2
    try:
        result = run(cfg)
    except (EvaluationError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except VgigaError as exc:  # the server refused, or could not be reached
        code = getattr(exc, "code", "")
        print(f"error: {code + ': ' if code else ''}{exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # e.g. a --server URL the client cannot use
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(describe(result))
    print(f"results in {cfg.out} ({outputs})")
    return 0


def evaluate_command(args: argparse.Namespace) -> int:
    from vgiga_sim import evaluate

    if args.server is None and not args.report_only:
        print("error: --server is required (or --report-only to rebuild the report)",
              file=sys.stderr)
        return 2
    merge = [Path(d) for d in args.merge]
    missing = [str(d) for d in merge if not (d / "summary.json").is_file()]
    if missing:  # before any round runs, not after all of them
        print(f"error: --merge: no summary.json in {', '.join(missing)} (an evaluate "
              "--out folder)", file=sys.stderr)
        return 2
    objects, seeds = split_selection(args.split, args.objects, args.seeds)
    return _main(
        lambda: evaluate.EvalConfig.from_dict({
            **_common(args), "object_set": objects, "rounds": args.rounds, "seeds": seeds,
            "workers": args.workers, "figure_steps": args.figure_steps,
            "ray_address": args.ray, "view": args.view, "input": args.input}),
        lambda cfg: (evaluate.rebuild_report(cfg, merge) if args.report_only
                     else evaluate.run_evaluation(cfg, merge)),
        evaluate.format_summary, "summary.json, table.md, report.md")


def diversity_command(args: argparse.Namespace) -> int:
    from vgiga_sim import diversity

    if args.server is None:
        print("error: --server is required", file=sys.stderr)
        return 2
    return _main(
        lambda: diversity.DiversityConfig.from_dict({
            **_common(args), "scenes": args.scenes, "scene_seed": args.scene_seed,
            "detect_seed": args.detect_seed, "gt_points": args.gt_points, "top_k": args.top_k,
            "temperatures": args.temperatures}),
        diversity.run_diversity, diversity.format_diversity, "diversity.json, report.md")
