#!/usr/bin/env python3
"""Why executed grasps fail: a per-model breakdown of an evaluation's `grasps.jsonl`.

    python scripts/grasp_failures.py RUNS/eval-packed [RUNS/eval-pile ...] [--json OUT]

For every model: executed grasps, outcomes (success / slipped_or_empty / collision...),
median predicted quality of successes and failures, the ROC AUC of the predicted quality
for success among the executed grasps (0.5 = the quality of the top-ranked grasp says
nothing about whether it holds), the TCP height above the table and the approach angle
from straight down, for successes and failures. Only the standard library and numpy.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

TABLE_HEIGHT = 0.05  # m, vgiga_proto.grid.TABLE_HEIGHT (kept import-free)


def approach_angle_deg(q: list[float]) -> float:
    """Angle between the grasp's +z (approach) axis and straight down, quaternion xyzw."""
    x, y = q[0], q[1]
    # R[2][2]: the world z component of the frame's z axis (unit quaternion)
    az = 1.0 - 2.0 * (x * x + y * y)
    return math.degrees(math.acos(max(-1.0, min(1.0, -az))))


def auc(pos: list[float], neg: list[float]) -> float | None:
    """P(score of a random positive > score of a random negative), ties counted half."""
    if not pos or not neg:
        return None
    p, n = np.asarray(pos), np.asarray(neg)
    greater = (p[:, None] > n[None, :]).sum() + 0.5 * (p[:, None] == n[None, :]).sum()
    return float(greater / (p.size * n.size))


def _median(v: list[float]) -> float | None:
    return float(np.median(v)) if v else None


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["success"]]
    bad = [r for r in rows if not r["success"]]
    return {
        "executed": len(rows),
        "success_rate": len(ok) / len(rows) if rows else None,
        "outcomes": dict(Counter(r.get("outcome", "?") for r in rows)),
        "quality_median_success": _median([r["quality"] for r in ok]),
        "quality_median_failure": _median([r["quality"] for r in bad]),
        "quality_auc": auc([r["quality"] for r in ok], [r["quality"] for r in bad]),
        "height_cm_median_success": _median([100 * (r["position"][2] - TABLE_HEIGHT)
                                             for r in ok]),
        "height_cm_median_failure": _median([100 * (r["position"][2] - TABLE_HEIGHT)
                                             for r in bad]),
        "approach_deg_median_success": _median([approach_angle_deg(r["orientation"])
                                                for r in ok]),
        "approach_deg_median_failure": _median([approach_angle_deg(r["orientation"])
                                                for r in bad]),
    }


def _fmt(v: object) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="evaluation folders (vgiga evaluate --out)")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON here")
    args = ap.parse_args(argv)
    out: dict[str, dict] = {}
    for run in args.runs:
        path = run / "grasps.jsonl"
        if not path.is_file():
            print(f"error: {path} does not exist (not an evaluation folder?)", file=sys.stderr)
            return 2
        by_model: dict[str, list[dict]] = defaultdict(list)
        with path.open() as f:
            for line in f:
                if line.strip():
                    r = json.loads(line)
                    by_model[r["model"]].append(r)
        out[run.name] = {m: summarise(rows) for m, rows in sorted(by_model.items())}
    cols = ["executed", "success_rate", "quality_median_success", "quality_median_failure",
            "quality_auc", "height_cm_median_success", "height_cm_median_failure",
            "approach_deg_median_success", "approach_deg_median_failure"]
    heads = ["run", "model", "grasps", "success", "q succ", "q fail", "q AUC",
             "h succ cm", "h fail cm", "appr succ", "appr fail", "outcomes"]
    print("| " + " | ".join(heads) + " |")
    print("|" + "---|" * len(heads))
    for run, models in out.items():
        for m, s in models.items():
            cells = [run, m] + [_fmt(s[c]) for c in cols]
            cells.append(", ".join(f"{k} {v}" for k, v in sorted(s["outcomes"].items())))
            print("| " + " | ".join(cells) + " |")
    if args.json:
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(out, indent=2) + "\n")
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
