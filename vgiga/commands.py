"""`vgiga train`, `vgiga export`, `vgiga calibrate` (argparse only; handlers imported when run)."""

from __future__ import annotations

import argparse
import textwrap
from collections.abc import Callable

from vgiga.config import MODEL_CONFIGS, model_config_keys


class _KeepLines(argparse.ArgumentDefaultsHelpFormatter):
    """Wraps each line of a description or epilog by itself (the key listing of
    `vgiga train --help` keeps one key a line)."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "\n".join(textwrap.fill(line, width, initial_indent=indent,
                                        subsequent_indent=indent + "    ")
                          for line in text.splitlines())


def register(add: Callable[..., argparse.ArgumentParser]) -> None:
    """Declare the subcommands through `add` (vgiga_cli.app.add_command)."""
    p = add(
        "train", handler="vgiga.train_cli:train_command", extra="core",
        help="train a registered model (giga, vgiga, vgiga-cvae) on a dataset directory",
    )
    p.add_argument("--dataset", required=True, help="dataset directory (docs/dataset_format.md)")
    p.add_argument("--model", required=True,
                   help=f"registered model name: {', '.join(sorted(MODEL_CONFIGS))}")
    p.add_argument("--out", required=True, help="run directory (checkpoints, metrics, curves)")
    p.add_argument("--epochs", type=int, default=None, help="epochs (default 10)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last epoch checkpoint, with "
                   "its saved config: only --epochs, --device and --dataset (the same "
                   "data, moved) may change")
    p.add_argument("--batch-size", type=int, default=None, help="batch size (default 32)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (default 2e-4)")
    p.add_argument("--seed", type=int, default=None, help="seed of everything (default 0)")
    p.add_argument("--val-fraction", type=float, default=None, help="validation share (0.1)")
    p.add_argument("--augment", action="store_true",
                   help="random 90-degree turns about z and z shifts (metres and voxels kept "
                        "consistent)")
    p.add_argument("--selection", default=None,
                   help="train on splits/<NAME>.json of the dataset (e.g. clean, balanced)")
    p.add_argument("--device", default=None, help="auto (cuda when present), cpu or cuda")
    p.add_argument("--grasps-per-item", type=int, default=None,
                   help="grasp points of one scene per item, sharing one encoder pass "
                        "(default 1, as GIGA)")
    p.add_argument("--occ-points", type=int, default=None,
                   help="occupancy points per item, drawn from the scene's stored ones "
                        "(default 2048, as GIGA)")
    p.add_argument("--max-steps-per-epoch", type=int, default=None,
                   help="cap on optimiser steps per epoch (smoke runs)")
    p.add_argument("--init", default=None, metavar="MODEL_DIR",
                   help="start from the weights of this model version directory (e.g. "
                        "models/vgiga/4; same registry model) instead of a fresh "
                        "initialisation: fine-tuning; epoch 0 of metrics.csv is its "
                        "validation on this run's split")
    p.add_argument("--init-encoder", default=None, metavar="MODEL_DIR",
                   help="start the encoder only from this model version's (any registry "
                        "model with the same encoder shapes); the decoders start fresh "
                        "and may have other shapes")
    p.add_argument("--freeze-encoder", action="store_true",
                   help="keep the encoder from --init or --init-encoder fixed: only the "
                        "decoders train")
    p.add_argument("--teacher", default=None, metavar="MODEL_DIR",
                   help="distil the encoder from this model version's (frozen) encoder: "
                        "the planes' normalised squared difference joins the loss (same "
                        "c_dim; e.g. a narrower U-Net learning models/vgiga-cvae/4's)")
    p.add_argument("--teacher-weight", type=float, default=None,
                   help="weight of the distillation term (default 1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="model config override, e.g. --set kl_weight=0.01 (repeatable; "
                        "VALUE in JSON; the keys are listed below, a key the model does "
                        "not have is refused)")
    p.formatter_class = _KeepLines
    p.epilog = "\n".join(["model config keys (--set KEY=VALUE), type = default (models):",
                          *("  " + line for line in model_config_keys())])

    e = add(
        "export", handler="vgiga.checkpoint:export_command", extra="core",
        help="copy a run's checkpoint into a model repository as models/NAME/VERSION",
    )
    e.add_argument("run_dir", help="run directory written by `vgiga train`")
    e.add_argument("--repo", required=True, help="model repository root (e.g. models/)")
    e.add_argument("--name", required=True, help="model name in the repository")
    e.add_argument("--version", required=True, help="version (directory name, e.g. 1)")
    e.add_argument("--which", choices=("best", "last"), default="best",
                   help="the best-validation-accuracy checkpoint or the last epoch's")
    e.add_argument("--replace", action="store_true",
                   help="overwrite an existing version (refused without it: versions are "
                        "written once)")

    c = add(
        "calibrate", handler="vgiga.calibrate:calibrate_command", extra="core",
        help="fit a model version's quality calibration on its own validation split and "
             "write it as a new version (same weights)",
    )
    c.add_argument("model_dir", help="model version directory, e.g. runs/vgiga-cvae/best")
    c.add_argument("--dataset", required=True,
                   help="the dataset the model was trained on (its card names the folder)")
    c.add_argument("--out", required=True, help="new model version directory, e.g. "
                                                "models/vgiga-cvae/5")
    c.add_argument("--selection", default=None,
                   help="dataset selection (default: the card's train_config)")
    c.add_argument("--val-fraction", type=float, default=None,
                   help="validation share of the run's split (default: the card's)")
    c.add_argument("--seed", type=int, default=None,
                   help="seed of the run's split (default: the card's)")
    c.add_argument("--num-samples", type=int, default=10,
                   help="latent samples per centre, as detect's default (10)")
    c.add_argument("--temperature", type=float, default=1.0,
                   help="latent temperature, as detect's default (1)")
    c.add_argument("--occupancy-dataset", action="append", default=None, metavar="DIR",
                   help="fresh scenes (validation objects and seeds; repeatable): also fit "
                        "the mesh level, the occupancy logit of the best IoU on their "
                        "samples")
