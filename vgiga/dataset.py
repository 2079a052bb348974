"""Reader of the dataset format (docs/dataset_format.md) for training; no simulator import.

The whole dataset is read into memory (TSDFs and occupancy points stay float16). One
item = one grasp point: its scene's TSDF, the grasp (normalised position, the two
flip-equivalent orientations, width in grid-edge units = metres / 0.30), every tried
yaw with its outcome and width (for multi-label models) and `occ_points` occupancy
samples of the scene drawn without replacement.

Randomness is a function of (seed, epoch, item) only, so an epoch is the same whatever
the number of workers and a resumed run repeats exactly.

Augmentation (optional, VGN's, see docs/model_core.md): a turn by k * 90 degrees about the
vertical axis through the workspace centre and an integer shift of whole voxels along z,
applied to the TSDF by index permutation (exact, no resampling) and to every position
and orientation in metres by the same rigid transform.
"""

from __future__ import annotations

import json
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch.utils.data import Dataset

from vgiga.rotations import flip_z_np
from vgiga_proto import grid

R = grid.RESOLUTION
REQUIRED = {
    "tsdf": (np.float16, (R, R, R)), "occ_points": (np.float16, None),
    "occ_labels": (np.bool_, None), "grasp_pos": (np.float32, None),
    "grasp_base_quat": (np.float32, None), "yaws": (np.float32, None),
    "yaw_outcome": (np.int8, None), "yaw_width": (np.float16, None),
    "label": (np.uint8, None), "quat": (np.float32, None), "width": (np.float16, None),
}
Z_RANGE = (6, 34)  # voxel z index the grasp lands on after a z shift (VGN's range)


class DatasetError(ValueError):
    """The dataset directory does not follow docs/dataset_format.md."""


@dataclass
class SceneArrays:
    """Everything of the dataset, stacked (S scenes, G grasp points in all)."""

    scene_ids: list[str]
    tsdf: np.ndarray  # (S, R, R, R) float16
    occ_points: list[np.ndarray]  # per scene (M, 3) float16, metres
    occ_labels: list[np.ndarray]  # per scene (M,) bool
    grasp_scene: np.ndarray  # (G,) int scene row
    grasp_index: np.ndarray  # (G,) index of the grasp inside its scene file
    pos: np.ndarray  # (G, 3) metres
    quat: np.ndarray  # (G, 4)
    width: np.ndarray  # (G,) metres
    label: np.ndarray  # (G,)
    yaw_quat: np.ndarray  # (G, K, 4)
    yaw_success: np.ndarray  # (G, K) bool
    yaw_width: np.ndarray  # (G, K) metres
    manifest: dict


def read_json(path: Path) -> object:
    """A JSON file of the dataset; DatasetError naming it when it is not JSON."""
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None


SELECTION_MARKS = ("cleaned", "balanced", "splits")  # what `vgiga balance` may change


def same_data(recorded: object, manifest: object) -> bool:
    """Two manifests describe the same scenes: equal but for the selection marks that
    `vgiga balance` sets (the scenes may not differ; the selections may be redone)."""
    if not isinstance(recorded, dict) or not isinstance(manifest, dict):
        return False
    return ({k: v for k, v in recorded.items() if k not in SELECTION_MARKS}
            == {k: v for k, v in manifest.items() if k not in SELECTION_MARKS})


def read_dataset(root: Path, selection: str | None = None) -> SceneArrays:
    """Read every finished scene of dataset `root` (optionally a splits/<selection>.json)."""
    root = Path(root)
    mpath = root / "manifest.json"
    if not mpath.is_file():
        raise DatasetError(f"{root}: no manifest.json (is this a vgiga dataset directory?)")
    manifest = read_json(mpath)
    if not isinstance(manifest, dict) or manifest.get("format") != "vgiga-dataset" or \
            manifest.get("format_version") != 1:
        got = (manifest.get("format"), manifest.get("format_version")) if isinstance(
            manifest, dict) else type(manifest).__name__
        raise DatasetError(f"{mpath}: expected format 'vgiga-dataset' version 1, got {got!r}")
    files = sorted(p for p in (root / "scenes").glob("*.npz") if not p.name.startswith("."))
    if not files:
        raise DatasetError(f"{root}/scenes: no scene files")
    chosen: dict[str, list[int]] | None = None
    if selection is not None:
        spath = root / "splits" / f"{selection}.json"
        if not spath.is_file():
            raise DatasetError(f"{spath}: selection {selection!r} not found")
        sel = read_json(spath)
        if not isinstance(sel, dict) or sel.get("format") != "vgiga-selection":
            raise DatasetError(f"{spath}: not a 'vgiga-selection' file")
        pairs = sel.get("grasps")
        if not isinstance(pairs, list) or not all(
                isinstance(x, list) and len(x) == 2 and isinstance(x[1], int) for x in pairs):
            raise DatasetError(f"{spath}: 'grasps' must be a list of [scene_id, grasp index] "
                               "pairs")
        chosen = {}
        for sid, gi in pairs:
            chosen.setdefault(str(sid), []).append(int(gi))
        # `vgiga balance` records the scene count it covered in the manifest, and
        # `vgiga generate --resume` drops that record when it adds scenes; a selection
        # written by hand (no clipping bounds) says nothing about coverage.
        splits = manifest.get("splits")
        covered = splits.get("scenes") if isinstance(splits, dict) else None
        by_balance = "lower_m" in sel
        if (covered is not None and covered != len(files)) or (covered is None and by_balance):
            made = (f"was made for {covered} scenes" if covered is not None else
                    "was made by `vgiga balance` before the dataset last grew")
            warnings.warn(f"{spath}: the selection {made}, and {root} now has {len(files)} "
                          f"scenes: scenes it does not list are not trained on; rerun "
                          f"`vgiga balance {root}`", stacklevel=2)
    ids, tsdfs, occ_p, occ_l = [], [], [], []
    per: dict[str, list[np.ndarray]] = {k: [] for k in
                                        ("scene", "gidx", "pos", "quat", "width", "label",
                                         "yq", "ys", "yw")}
    for path in files:
        sid = path.stem
        if chosen is not None and sid not in chosen:
            continue
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in REQUIRED if k in z}
        except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError) as exc:
            raise DatasetError(f"{path}: not a readable scene file ({type(exc).__name__}: "
                               f"{exc})") from None
        missing = sorted(set(REQUIRED) - set(data))
        if missing:
            raise DatasetError(f"{path}: missing arrays {missing}")
        _check_scene(path, data)
        g = data["label"].shape[0]
        rows = np.arange(g) if chosen is None else np.asarray(sorted(chosen[sid]))
        if rows.size and (rows.max() >= g or rows.min() < 0):
            raise DatasetError(f"selection {selection!r}: grasp index out of range for {sid}")
        s = len(ids)
        ids.append(sid)
        tsdfs.append(data["tsdf"])
        occ_p.append(data["occ_points"])
        occ_l.append(data["occ_labels"].astype(bool))
        base = Rotation.from_quat(data["grasp_base_quat"][rows].astype(np.float64))
        k = data["yaws"].shape[0]
        yq = np.stack([(base * Rotation.from_euler("z", float(a))).as_quat()
                       for a in data["yaws"]], axis=1) if rows.size else np.zeros((0, k, 4))
        per["scene"].append(np.full(rows.size, s))
        per["gidx"].append(rows)
        per["pos"].append(data["grasp_pos"][rows])
        per["quat"].append(data["quat"][rows])
        per["width"].append(data["width"][rows].astype(np.float32))
        per["label"].append(data["label"][rows])
        per["yq"].append(yq.astype(np.float32))
        per["ys"].append(data["yaw_outcome"][rows] == 0)
        per["yw"].append(data["yaw_width"][rows].astype(np.float32))
    if not ids:
        raise DatasetError(f"{root}: the selection {selection!r} matches no scene")
    cat = {k: np.concatenate(v) for k, v in per.items()}
    return SceneArrays(ids, np.stack(tsdfs), occ_p, occ_l, cat["scene"], cat["gidx"],
                       cat["pos"], cat["quat"], cat["width"], cat["label"], cat["yq"],
                       cat["ys"], cat["yw"], manifest)


def _check_scene(path: Path, d: dict[str, np.ndarray]) -> None:
    if d["tsdf"].shape != (R, R, R):
        raise DatasetError(f"{path}: tsdf has shape {d['tsdf'].shape}, expected {(R, R, R)}")
    g = d["label"].shape[0]
    k = d["yaws"].shape[0]
    want = {"grasp_pos": (g, 3), "grasp_base_quat": (g, 4), "quat": (g, 4), "width": (g,),
            "yaw_outcome": (g, k), "yaw_width": (g, k)}
    for key, shape in want.items():
        if d[key].shape != shape:
            raise DatasetError(f"{path}: {key} has shape {d[key].shape}, expected {shape}")
    m = d["occ_labels"].shape[0]
    if d["occ_points"].shape != (m, 3):
        raise DatasetError(f"{path}: occ_points has shape {d['occ_points'].shape}, "
                           f"expected {(m, 3)}")
    for key in ("tsdf", "occ_points", "grasp_pos", "quat", "grasp_base_quat"):
        if not np.all(np.isfinite(d[key])):
            raise DatasetError(f"{path}: {key} has NaN or Inf values")


def augment_transform(k: int, dz: int) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transform (R (3, 3), t (3,)) in metres of a k * 90 degree turn about the
    vertical axis through the workspace centre followed by a z shift of dz voxels."""
    rot = Rotation.from_euler("z", k * np.pi / 2).as_matrix()
    c = np.array([grid.SIZE / 2, grid.SIZE / 2, 0.0])
    t = c - rot @ c + np.array([0.0, 0.0, dz * grid.VOXEL_SIZE])
    return rot, t


def augment_tsdf(tsdf: np.ndarray, k: int, dz: int) -> np.ndarray:
    """The TSDF of the transformed scene (`augment_transform`): voxels that come from
    outside the grid are 0 (unobserved)."""
    out = np.rot90(tsdf, k, axes=(0, 1))
    shifted = np.zeros_like(out)
    if dz >= 0:
        shifted[:, :, dz:] = out[:, :, : R - dz]
    else:
        shifted[:, :, :dz] = out[:, :, -dz:]
    return shifted


PER_GRASP = ("pos", "label", "rotations", "width", "yaw_rotations", "yaw_success",
             "yaw_width")


def make_item(a: SceneArrays, rows: np.ndarray, rng: np.random.Generator, occ_points: int,
              augment: bool) -> dict[str, torch.Tensor]:
    """Tensors of grasp points `rows` (G,) of one scene: the scene's TSDF and occupancy
    sample once, every per-grasp tensor with a leading G dim; one augmentation for all."""
    s = int(a.grasp_scene[rows[0]])
    if np.any(a.grasp_scene[rows] != s):
        raise ValueError("make_item: rows of different scenes")
    tsdf = a.tsdf[s].astype(np.float32)
    pos = a.pos[rows].astype(np.float64)
    quat = a.quat[rows].astype(np.float64)
    yq = a.yaw_quat[rows].astype(np.float64)
    m = a.occ_points[s].shape[0]
    take = rng.choice(m, size=min(occ_points, m), replace=False)
    if take.size < occ_points:  # fewer samples than asked: repeat some
        take = np.concatenate([take, rng.choice(m, occ_points - take.size)])
    occ = a.occ_points[s][take].astype(np.float64)
    occ_l = a.occ_labels[s][take]
    if augment:
        k = int(rng.integers(4))
        kz = np.floor(pos[:, 2] / grid.VOXEL_SIZE).astype(int)
        lo, hi = Z_RANGE[0] - kz.min(), Z_RANGE[1] - kz.max()
        dz = int(rng.integers(lo, hi + 1)) if lo <= hi else 0
        rot, t = augment_transform(k, dz)
        tsdf = augment_tsdf(tsdf, k, dz)
        pos = pos @ rot.T + t
        occ = occ @ rot.T + t
        turn = Rotation.from_matrix(rot)
        quat = (turn * Rotation.from_quat(quat)).as_quat()
        yq = (turn * Rotation.from_quat(yq.reshape(-1, 4))).as_quat().reshape(yq.shape)
    quat = quat.astype(np.float32)
    yq = yq.astype(np.float32)
    return {
        "tsdf": torch.from_numpy(np.ascontiguousarray(tsdf)),
        "pos": torch.from_numpy(grid.world_to_normalized(pos).astype(np.float32)),
        "label": torch.from_numpy(a.label[rows].astype(np.float32)),
        "rotations": torch.from_numpy(np.stack([quat, flip_z_np(quat)], axis=1)),
        "width": torch.from_numpy(a.width[rows] / grid.SIZE),
        "occ_points": torch.from_numpy(grid.world_to_normalized(occ).astype(np.float32)),
        "occ_labels": torch.from_numpy(occ_l.astype(np.float32)),
        "yaw_rotations": torch.from_numpy(np.stack([yq, flip_z_np(yq)], axis=2)),
        "yaw_success": torch.from_numpy(a.yaw_success[rows].astype(np.float32)),
        "yaw_width": torch.from_numpy(a.yaw_width[rows] / grid.SIZE),
    }


class GraspDataset(Dataset):
    """One item per grasp point of `rows` (indices into `arrays`' grasp points)."""

    def __init__(self, arrays: SceneArrays, rows: np.ndarray, occ_points: int, seed: int,
                 augment: bool = False) -> None:
        self.a = arrays
        self.rows = np.asarray(rows, dtype=np.int64)
        self.occ_points = occ_points
        self.seed = seed
        self.augment = augment
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return int(self.rows.size)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        g = int(self.rows[i])
        rng = np.random.default_rng([self.seed, self.epoch, g])
        item = make_item(self.a, np.array([g]), rng, self.occ_points, self.augment)
        return {k: (v[0] if k in PER_GRASP else v) for k, v in item.items()}


class SceneGroupDataset(Dataset):
    """Items of `group` grasp points of one scene each, so that one encoder pass serves
    `group` grasps. Per epoch every scene's rows are shuffled and cut into groups; the
    last group of a scene is filled up with other rows of that scene. An item's `real`
    (G,) bool marks the rows that are not such fillers, so that validation scores every
    grasp point once (the fillers would weigh some points twice)."""

    def __init__(self, arrays: SceneArrays, rows: np.ndarray, group: int, occ_points: int,
                 seed: int, augment: bool = False) -> None:
        self.a = arrays
        rows = np.asarray(rows, dtype=np.int64)
        self.by_scene = [rows[arrays.grasp_scene[rows] == s]
                         for s in np.unique(arrays.grasp_scene[rows])]
        self.group = group
        self.occ_points = occ_points
        self.seed = seed
        self.augment = augment
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        self.groups: list[np.ndarray] = []
        self.real: list[np.ndarray] = []
        for rs in self.by_scene:
            rng = np.random.default_rng([self.seed, epoch, int(self.a.grasp_scene[rs[0]])])
            perm = rng.permutation(rs)
            pad = (-perm.size) % self.group
            real = np.concatenate([np.ones(perm.size, bool), np.zeros(pad, bool)])
            perm = np.concatenate([perm, rng.choice(rs, pad)])
            self.groups += list(perm.reshape(-1, self.group))
            self.real += list(real.reshape(-1, self.group))

    def __len__(self) -> int:
        return len(self.groups)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, self.epoch, 1 << 40, i])
        item = make_item(self.a, self.groups[i], rng, self.occ_points, self.augment)
        item["real"] = torch.from_numpy(self.real[i].copy())
        return item


def split_rows(arrays: SceneArrays, val_fraction: float, seed: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train/validation split. By scene (no scene in both) when there are enough
    scenes for at least one validation scene, else by grasp point."""
    n_scenes = len(arrays.scene_ids)
    rng = np.random.default_rng([seed, 12345])
    all_rows = np.arange(arrays.label.shape[0])
    if val_fraction <= 0:
        return all_rows, all_rows[:0]
    n_val_scenes = round(val_fraction * n_scenes)
    if n_val_scenes >= 1 and n_scenes - n_val_scenes >= 1:
        val_scenes = rng.permutation(n_scenes)[:n_val_scenes]
        is_val = np.isin(arrays.grasp_scene, val_scenes)
    else:
        n_val = max(1, round(val_fraction * all_rows.size))
        is_val = np.zeros(all_rows.size, bool)
        is_val[rng.permutation(all_rows.size)[:n_val]] = True
    return all_rows[~is_val], all_rows[is_val]
