"""The output folder's round records and logs, and the checks that a rerun may reuse them."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from vgiga_sim import viewer_rounds
from vgiga_sim.evaluate.settings import (
    PROTOCOL_BEFORE,
    PROTOCOL_KEYS,
    EvalConfig,
    EvaluationError,
    ModelRef,
)
from vgiga_sim.files import atomic_write
from vgiga_sim.scenes import get_scene_kind


def append_lines(path: Path, lines: list[str]) -> None:
    if not lines:
        return
    with open(path, "a") as f:
        f.write("".join(line + "\n" for line in lines))
        f.flush()


def round_path(out: Path, label: str, seed: int, round_id: int) -> Path:
    return out / "rounds" / label / f"{seed}-{round_id}.json"


ROUND_CSV_FIELDS = ("model", "seed", "round", "scene_seed", "objects", "attempts",
                    "successes", "end", "versions", "seconds")


def grasp_log_lines(rec: dict[str, Any]) -> list[str]:
    return [json.dumps({"model": rec["model"], "seed": rec["seed"], "round": rec["round"],
                        **step}) for step in rec["steps"]]


def round_row(rec: dict[str, Any]) -> dict[str, Any]:
    row = {k: rec[k] for k in ROUND_CSV_FIELDS if k not in ("versions",)}
    row["versions"] = " ".join(str(v) for v in sorted({s["model_version"] for s in rec["steps"]}))
    return row


def csv_text(rows: list[dict[str, Any]], header: bool) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=ROUND_CSV_FIELDS, lineterminator="\n")
    if header:
        w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def load_rounds(out: Path, label: str, cfg: EvalConfig) -> dict[tuple[int, int], dict[str, Any]]:
    """Finished rounds of one model among cfg's seeds and rounds: {(seed, round): record}
    (a folder may hold more, from an earlier run with more seeds or rounds)."""
    recs = {}
    for p in sorted((out / "rounds" / label).glob("*.json")):
        rec = json.loads(p.read_text())
        if rec["seed"] in cfg.seeds and rec["round"] < cfg.rounds:
            recs[(rec["seed"], rec["round"])] = rec
    return recs


def check_resume(cfg: EvalConfig, out: Path) -> None:
    path = out / "config.json"
    if not path.exists():
        return
    old = json.loads(path.read_text())
    if old.get("object_set") is None and "scene" in old:
        # written before runs recorded their object set by name, when the kind's default
        # test set was the procedural one ("blocks")
        old["object_set"] = get_scene_kind(old["scene"]).object_set("blocks")
    changed = [f"{k}: was {old.get(k, PROTOCOL_BEFORE.get(k))!r}, now {getattr(cfg, k)!r}"
               for k in PROTOCOL_KEYS if old.get(k, PROTOCOL_BEFORE.get(k)) != getattr(cfg, k)]
    if changed:
        raise EvaluationError(f"{out} holds rounds of a different protocol ({'; '.join(changed)})"
                              "; use another --out or the same settings")
    # A rerun may add seeds, rounds and models; one that leaves some out would rewrite the
    # logs, summary and report without the rounds already run.
    old_models = set(old.get("models") or ["(the default model)"])
    new_models = set(cfg.models or ["(the default model)"])
    dropped = [f"seeds {sorted(set(old.get('seeds', [])) - set(cfg.seeds))}"
               if set(old.get("seeds", [])) - set(cfg.seeds) else "",
               f"rounds {cfg.rounds}..{old['rounds'] - 1}"
               if old.get("rounds", 0) > cfg.rounds else "",
               f"models {sorted(old_models - new_models)}" if old_models - new_models else ""]
    dropped = [d for d in dropped if d]
    if dropped:
        raise EvaluationError(f"{out} holds a run of --seeds {old.get('seeds')} --rounds "
                              f"{old.get('rounds')} --model {old.get('models') or '(default)'}; "
                              f"this one leaves out {', '.join(dropped)}, so its report would "
                              "drop them: pass them too (a rerun may add seeds, rounds and "
                              "models) or use another --out")


def check_round_version(path: Path, model: ModelRef, out: Path) -> None:
    """A finished round is reused on resume only if the version that answered it is the
    one the server answers with now: an unpinned model that got a new version would
    otherwise mix two checkpoints in one row of the table."""
    if model.serving is None:
        return
    rec = json.loads(path.read_text())
    old = sorted({int(q["model_version"]) for q in rec.get("requests", [])
                  if q.get("model_version") is not None})
    if old and old != [model.serving]:
        was = ", ".join(str(v) for v in old)
        raise EvaluationError(
            f"{out} holds rounds of {model.label} answered by version {was}, but the server "
            f"now answers with version {model.serving}; use another --out, or pin the old "
            f"version (--model {model.name}:{old[0]})")
    # every request records its digest; rounds written before that carry it in their steps
    digests = sorted({q["model_digest"] for q in rec.get("requests", []) + rec.get("steps", [])
                      if q.get("model_digest")})
    other = [d for d in digests if d != model.digest]
    if model.digest and other:
        raise EvaluationError(
            f"{out} holds rounds of {model.label} version {model.serving} answered by other "
            f"weights (digest {other[0][:12]}, now {model.digest[:12]}: the version was "
            "replaced); use another --out")


def store_round(out: Path, rec: dict[str, Any], snapshots: dict[str, bytes]) -> None:
    """Keep a finished round: its pictures, its file (what a rerun skips on), the logs."""
    for name, data in snapshots.items():
        folder = "viewer" if viewer_rounds.is_round_file(name) else "figures"
        atomic_write(out / folder / rec["model"] / name, data)
    atomic_write(round_path(out, rec["model"], rec["seed"], rec["round"]), json.dumps(rec))
    append_lines(out / "grasps.jsonl", grasp_log_lines(rec))
    csv_path = out / "rounds.csv"
    append_lines(csv_path, csv_text([round_row(rec)],
                                      header=not csv_path.exists()).splitlines())
