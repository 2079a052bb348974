"""The benchmark report: a Table I-style Markdown table, per-seed results, plots and
Fig. 5-style pictures of returned grasps drawn into off-screen renders of the scene.

Reads only what `evaluate` and `diversity` wrote under their output folder (JSON and
npz files), so a report can be rebuilt at any time with `vgiga evaluate --report-only`.

Frames and units: grasp poses in the world frame of `vgiga_proto.grid` (metres,
quaternions (x, y, z, w), grasp frame +z approach, fingers along y); a camera is given by
its 3x3 pinhole intrinsic K (pixels) and its extrinsic T_cam_world (4x4, camera +z
forward, +x right, +y down, docs/simulation.md).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # off-screen: the harness runs on headless machines and in workers
import matplotlib.pyplot as plt
import numpy as np
from scipy.spatial.transform import Rotation

from vgiga_proto import grid
from vgiga_sim.files import atomic_write

SCENE_TITLES = {"pile": "Pile", "packed": "Packed"}


def _save_figure(fig: plt.Figure, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)


def _pm(stat: Mapping[str, object]) -> str:
    return f"{stat['mean']:.2f} ± {stat['std']:.2f}"


# --------------------------------------------------------------------------- tables


def table_one(results: Mapping[str, Mapping[str, Mapping[str, object]]]) -> str:
    """Markdown table laid out like the paper's Table I.

    `results` maps a scene kind ("pile", "packed") to {model label: summary} where a
    summary holds {"gsr": {"mean", "std"}, "dr": {...}}. One row per model, two columns
    (GSR, DR: mean ± population std over seeds, percent) per scene kind; a model missing
    from a scene shows "–"."""
    scenes = [s for s in ("pile", "packed") if s in results] + sorted(
        s for s in results if s not in ("pile", "packed"))
    models: list[str] = []
    for s in scenes:
        models += [m for m in results[s] if m not in models]
    head = "| Method | " + " | ".join(
        f"{SCENE_TITLES.get(s, s)} GSR (%) | {SCENE_TITLES.get(s, s)} DR (%)" for s in scenes
    ) + " |"
    rule = "|---|" + "---|---|" * len(scenes)
    rows = []
    for m in models:
        cells = []
        for s in scenes:
            summary = results[s].get(m)
            cells += ([_pm(summary["gsr"]), _pm(summary["dr"])] if summary else ["–", "–"])
        rows.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *rows]) + "\n"


def per_seed_table(summary: Mapping[str, Mapping[str, object]]) -> str:
    """Markdown table: one row per (model, seed) with GSR, DR, and the round counts."""
    lines = ["| Model | Seed | GSR (%) | DR (%) | Rounds | Attempts | Successes | Objects |",
             "|---|---|---|---|---|---|---|---|"]
    for model, s in summary.items():
        for i, seed in enumerate(s["seeds"]):
            ps = s["per_seed"][str(seed)]
            lines.append(
                f"| {model} | {seed} | {s['gsr']['val'][i]:.2f} | {s['dr']['val'][i]:.2f} | "
                f"{ps['rounds']} | {ps['attempts']} | {ps['successes']} | {ps['objects']} |")
    return "\n".join(lines) + "\n"


def per_object_table(summary: Mapping[str, Mapping[str, Any]]) -> str | None:
    """Markdown table: one row per object aimed at, per model its successes / attempts
    and GSR; None when no model's rounds record targets."""
    models = {m: s["per_object"] for m, s in summary.items() if s.get("per_object")}
    if not models:
        return None
    names = sorted({n for t in models.values() for n in t})
    lines = ["| Object | " + " | ".join(models) + " |", "|---" * (len(models) + 1) + "|"]
    for name in names:
        cells = []
        for t in models.values():
            c = t.get(name)
            cells.append("" if c is None else f"{c['successes']} / {c['attempts']} "
                         f"({100.0 * c['successes'] / c['attempts']:.0f} %)")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- grasp glyphs


def gripper_segments(position: Sequence[float], quat: Sequence[float], width: float
                     ) -> np.ndarray:
    """Line segments (4, 2, 3) of a parallel-jaw glyph in world metres: the two fingers
    (y = ±width/2, z from 0 to the finger depth), the palm joining them at z = 0, and a
    stem behind the palm along -z (where the hand comes from)."""
    h = width / 2.0
    d = grid.FINGER_DEPTH
    local = np.array([
        [[0.0, -h, 0.0], [0.0, -h, d]],
        [[0.0, h, 0.0], [0.0, h, d]],
        [[0.0, -h, 0.0], [0.0, h, 0.0]],
        [[0.0, 0.0, -0.04], [0.0, 0.0, 0.0]],
    ])
    r = Rotation.from_quat(np.asarray(quat, dtype=np.float64))
    return r.apply(local.reshape(-1, 3)).reshape(4, 2, 3) + np.asarray(position)


def project(points: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) (u right, v down) of world points (..., 3); points behind
    the camera come back as NaN."""
    p = np.asarray(points, dtype=np.float64)
    cam = p @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = cam[..., 2:3]
    uv = (cam[..., :2] / np.where(z > 1e-6, z, np.nan)) @ K[:2, :2].T + K[:2, 2]
    return uv


def draw_grasps(ax: plt.Axes, rgb: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray,
                positions: np.ndarray, quats: np.ndarray, widths: np.ndarray,
                qualities: np.ndarray, chosen: int | None = None) -> None:
    """Draw `rgb` and the grasps over it, coloured by predicted quality (viridis, 0..1); the
    executed grasp (`chosen`) is drawn thicker in red."""
    ax.imshow(rgb)
    cmap = plt.get_cmap("viridis")
    order = np.argsort(qualities)  # best drawn last, on top
    for i in order:
        segs = project(gripper_segments(positions[i], quats[i], widths[i]), K, T_cam_world)
        is_chosen = chosen is not None and i == chosen
        color = "red" if is_chosen else cmap(float(qualities[i]))
        for s in segs:
            ax.plot(s[:, 0], s[:, 1], color=color, linewidth=2.2 if is_chosen else 0.9)
    x0, y0, x1, y1 = _crop_box(rgb.shape, K, T_cam_world, positions)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)
    ax.set_axis_off()


def _crop_box(shape: tuple[int, ...], K: np.ndarray, T_cam_world: np.ndarray,
              positions: np.ndarray, margin: float = 0.06) -> tuple[float, float, float, float]:
    """Pixel box (x0, y0, x1, y1) around the table's middle and the grasps: the workspace
    is small in a 640x480 view from 0.6 m, so the picture zooms onto what matters."""
    lo, hi = np.array([0.06, 0.06, grid.TABLE_HEIGHT]), np.array([0.24, 0.24, 0.16])
    if len(positions):
        lo = np.minimum(lo, np.min(positions, axis=0) - margin)
        hi = np.maximum(hi, np.max(positions, axis=0) + margin)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    uv = project(corners, K, T_cam_world)
    uv = uv[np.isfinite(uv).all(axis=1)]
    if len(uv) == 0:
        return 0.0, 0.0, float(shape[1]), float(shape[0])
    x0, y0 = np.clip(uv.min(axis=0), 0, None)
    x1, y1 = np.minimum(uv.max(axis=0), [shape[1], shape[0]])
    return float(x0), float(y0), float(x1), float(y1)


def figure_grid(snapshots: Mapping[str, Sequence[Path]], path: Path) -> Path | None:
    """Fig. 5-style picture: one column per model, one row per captured step, each the
    off-screen render with every returned grasp drawn in. `snapshots` maps a model label
    to its npz files (written by `evaluate`), in step order."""
    models = [m for m, files in snapshots.items() if files]
    if not models:
        return None
    rows = max(len(snapshots[m]) for m in models)
    fig, axes = plt.subplots(rows, len(models), figsize=(4.2 * len(models), 3.3 * rows),
                             squeeze=False)
    for c, model in enumerate(models):
        for r in range(rows):
            ax = axes[r, c]
            ax.set_axis_off()
            if r >= len(snapshots[model]):
                continue
            with np.load(snapshots[model][r]) as z:
                chosen = int(z["chosen"]) if int(z["chosen"]) >= 0 else None
                draw_grasps(ax, z["rgb"], z["K"], z["extrinsic"], z["positions"], z["quats"],
                            z["widths"], z["qualities"], chosen)
                title = f"{model}: seed {int(z['seed'])} round {int(z['round'])} " \
                        f"step {int(z['step'])}\n{len(z['qualities'])} grasps, " \
                        f"executed: {z['outcome']!s}"
            ax.set_title(title, fontsize=8)
    fig.suptitle("Returned grasps (colour = predicted quality, red = executed)", fontsize=10)
    _save_figure(fig, path)
    return path


# --------------------------------------------------------------------------- plots


def plot_per_seed(summary: Mapping[str, Mapping[str, object]], path: Path) -> Path:
    """Bar chart of GSR and DR per seed and model."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    models = list(summary)
    width = 0.8 / max(1, len(models))
    for ax, key, name in ((axes[0], "gsr", "GSR (%)"), (axes[1], "dr", "DR (%)")):
        for i, m in enumerate(models):
            seeds = summary[m]["seeds"]
            x = np.arange(len(seeds)) + i * width
            ax.bar(x, summary[m][key]["val"], width=width, label=m)
            ax.set_xticks(np.arange(len(seeds)) + width * (len(models) - 1) / 2,
                          [str(s) for s in seeds])
        ax.set_xlabel("seed")
        ax.set_ylabel(name)
        ax.set_ylim(0, 100)
    axes[0].legend(fontsize=8)
    _save_figure(fig, path)
    return path


def plot_success_coverage(curves: Mapping[str, Mapping[str, Sequence[float]]], path: Path
                          ) -> Path:
    """Success rate of the top-k returned grasps against the ground-truth coverage they
    reach, k = 1..K, one line per model (mean over the diversity scenes)."""
    fig, ax = plt.subplots(figsize=(4.8, 3.8))
    for model, c in curves.items():
        ax.plot(c["coverage"], c["success"], marker=".", label=model)
    ax.set_xlabel("coverage of ground-truth successful grasps")
    ax.set_ylabel("success rate of the top-k grasps")
    ax.set_xlim(left=0)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save_figure(fig, path)
    return path


def plot_tradeoff(sweep: Mapping[str, Sequence[Mapping[str, float]]], path: Path) -> Path:
    """Diversity (distinct grasps after pose NMS and coverage) against quality (simulated
    success rate of the top-k grasps) over the temperature sweep, one line per model,
    each point labelled with its temperature."""
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.8))
    for model, points in sweep.items():
        t = [p["temperature"] for p in points]
        prec = [p["precision"] for p in points]
        for ax, key in ((axes[0], "distinct"), (axes[1], "coverage")):
            x = [p[key] for p in points]
            ax.plot(x, prec, marker="o", label=model)
            for xi, yi, ti in zip(x, prec, t, strict=True):
                ax.annotate(f"T={ti:g}", (xi, yi), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
    top = max([p["coverage"] for points in sweep.values() for p in points], default=0.0)
    axes[1].set_xlim(0, max(0.05, 1.1 * top))
    axes[0].set_xlim(left=0)
    axes[0].set_xlabel("distinct grasps after NMS (3 cm, 30°)")
    axes[1].set_xlabel("coverage of ground-truth successful grasps")
    for ax in axes:
        ax.set_ylabel("precision (success rate of top-k)")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Diversity / quality trade-off over sampling temperature", fontsize=10)
    _save_figure(fig, path)
    return path


# --------------------------------------------------------------------------- report.md


def _diversity_table(div: Mapping[str, object]) -> str:
    lines = ["| Model | Coverage | Precision@k | Distinct (NMS) | Spread at a centre (°) | "
             "Grasps returned |", "|---|---|---|---|---|---|"]
    for model, m in div["models"].items():
        lines.append(
            f"| {model} | {m['coverage']:.3f} | {m['precision']:.3f} | "
            f"{m['distinct']:.1f} | {m['spread_deg']:.1f} | {m['returned']:.1f} |")
    return "\n".join(lines) + "\n"


def load_results(folders: Sequence[Path]) -> dict[str, dict[str, Mapping[str, object]]]:
    """{scene kind: {model: summary}} from the summary.json of evaluation folders, e.g. a
    pile run and a packed run, for one Table I; a later folder wins on a clash."""
    results: dict[str, dict[str, Mapping[str, object]]] = {}
    for folder in folders:
        path = Path(folder) / "summary.json"
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist: not an evaluation folder")
        for label, summary in json.loads(path.read_text()).items():
            results.setdefault(summary["scene"], {})[label] = summary
    return results


def _snapshot_order(path: Path) -> tuple[int, ...]:
    """Numeric (seed, round, step) of a snapshot named "<seed>-<round>-<step>.npz"."""
    return tuple(int(part) for part in path.stem.split("-"))


def write_report(out: Path, merge: Sequence[Path] = ()) -> Path:
    """(Re)build `out/report.md` and its PNGs from what is under `out`: summary.json
    (evaluation), diversity.json (diversity run) and figures/ (snapshots). Table I also
    holds the runs of the `merge` folders (e.g. the other scene kind)."""
    out = Path(out)
    parts = ["# Clutter-removal benchmark\n"]
    summary_path = out / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        cfg = json.loads((out / "config.json").read_text())
        object_set = next(iter(summary.values()))["object_set"] if summary else "?"
        parts.append(
            f"Scene `{cfg['scene']}`, object set `{object_set}`, noise `{cfg['noise']}`, "
            f"{cfg['rounds']} rounds × seeds {cfg['seeds']}, {cfg['num_objects']} objects per "
            f"round, view `{cfg.get('view', 'side')}`, input `{cfg.get('input', 'tsdf')}`, "
            f"stop after {cfg['max_consecutive_failures']} "
            f"consecutive failures. Server `{cfg['server']}` ({cfg['transport']}). "
            f"GSR and DR in percent, mean ± population std over seeds.\n")
        incomplete = {m: s["missing_rounds"] for m, s in summary.items() if s["missing_rounds"]}
        if incomplete:
            parts.append(f"**Incomplete run**: missing rounds {incomplete}; rerun the same "
                         "command to finish it.\n")
        parts.append("## Table I\n\n" + table_one(load_results([*merge, out])))
        parts.append("## Per seed\n\n" + per_seed_table(summary))
        parts.append(f"![per seed]({plot_per_seed(summary, out / 'per_seed.png').name})\n")
        if (objects := per_object_table(summary)) is not None:
            parts.append("## Per object\n\nGrasp attempts by the object nearest the grasp "
                         "centre before the grasp: successes / attempts (GSR).\n\n" + objects)
        lines = ["| Model | Versions answering | Mean detect latency (ms) | "
                 "Mean round time (s) | Round ends |", "|---|---|---|---|---|"]
        for m, s in summary.items():
            ends = ", ".join(f"{k} {v}" for k, v in s["end_reasons"].items())
            lines.append(f"| {m} | {', '.join(map(str, s['versions']))} | "
                         f"{s['latency_ms_mean']:.1f} | {s['round_seconds_mean']:.2f} | {ends} |")
        parts.append("## Runs\n\n" + "\n".join(lines) + "\n")
    order = list(summary) if summary_path.exists() else []
    folders = sorted((p for p in (out / "figures").glob("*") if p.is_dir()),
                     key=lambda p: (order.index(p.name) if p.name in order else len(order),
                                    p.name))
    snapshots = {p.name: sorted(p.glob("*.npz"), key=_snapshot_order) for p in folders}
    fig = figure_grid(snapshots, out / "grasps.png") if snapshots else None
    if fig is not None:
        parts.append(f"## Returned grasps (Fig. 5 style)\n\n![grasps]({fig.name})\n")
    rounds = sorted((out / "viewer").glob("*/*.json"))
    if rounds:
        parts.append(
            f"## Step through the rounds\n\n{len(rounds)} round files under `viewer/` (per "
            "detect step: the volume sent, every grasp returned, the one executed and its "
            "outcome). Open the server's `/viewer` and choose them under *Evaluation rounds* "
            f"(docs/viewer.md); e.g. `{rounds[0].relative_to(out)}`.\n")
    div_path = out / "diversity.json"
    if div_path.exists():
        div = json.loads(div_path.read_text())
        parts.append(
            f"## Diversity\n\n{sum('skipped' not in sc for sc in div['scenes'])} test scenes, "
            f"{div['gt_total']} ground-truth successful grasps from dense sampling in the "
            f"simulator; coverage at {div['config']['cover_dist']*100:g} cm / "
            f"{div['config']['cover_angle_deg']:g}°, precision = simulated success rate of "
            f"the top {div['config']['top_k']} grasps, NMS at "
            f"{div['config']['nms_dist']*100:g} cm / {div['config']['nms_angle_deg']:g}° "
            f"(a 180° flip about the approach axis is the same grasp).\n\n"
            + _diversity_table(div))
        curve = plot_success_coverage({m: v["curve"] for m, v in div["models"].items()},
                                      out / "success_coverage.png")
        parts.append(f"![success-coverage]({curve.name})\n")
        if div.get("sweep"):
            trade = plot_tradeoff(div["sweep"], out / "tradeoff.png")
            parts.append(f"![trade-off]({trade.name})\n")
    path = out / "report.md"
    atomic_write(path, "\n".join(parts))
    return path


def write_table(out: Path, merge: Sequence[Path] = ()) -> Path:
    """Write `out/table.md` (Table I layout) for the run in `out` and those in `merge`."""
    path = Path(out) / "table.md"
    atomic_write(path, table_one(load_results([*merge, out])))
    return path
