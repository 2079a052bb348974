"""Subcommands of the simulation harness (argparse only; handlers imported when run).

Other harness commands (data generation, evaluation) register here too: add a call to
`add_command` in `register`.
"""

from __future__ import annotations

import argparse

from vgiga.cli import add_command


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "scene", handler="vgiga_sim.scene_cmd:scene_command", extra="sim",
        help="build a pile or packed clutter scene; write its spec, TSDF and a picture",
        description="Build a clutter scene in PyBullet and write DIR/scene.json (the spec "
                    "it can be rebuilt from), DIR/tsdf.npy (float32 (40, 40, 40), the wire "
                    "encoding the service takes: (tsdf + 1) / 2, 0 = unobserved) and "
                    "DIR/scene.png. Same seed, same scene.",
    )
    p.add_argument("--kind", default="pile", help="scene kind: pile or packed")
    p.add_argument("--objects", default=None,
                   help="object set name (pile/train, pile/test, packed/train, packed/test, "
                        "blocks, primitives) or a folder of .urdf/.obj files "
                        "(default: the kind's test set)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything in the scene")
    p.add_argument("--count", type=int, default=5, help="objects requested")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--noise", default="none", help="depth noise: none, dex, trans or norm")
    p.add_argument("--views", default="side",
                   help="'side' (GIGA's single evaluation side view) or 'circle:N' "
                        "(VGN's N views on a circle)")
    p.add_argument("--from-spec", default=None, metavar="SCENE_JSON",
                   help="rebuild this scene spec instead of generating one")
