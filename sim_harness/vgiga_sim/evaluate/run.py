"""A whole run: resume checks, the rounds to play, their results stored, the summary and
report."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable, Sequence
from contextlib import closing
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from vgiga_sim import metrics, report
from vgiga_sim.evaluate.records import (
    append_lines,
    check_resume,
    check_round_version,
    csv_text,
    grasp_log_lines,
    load_rounds,
    round_path,
    round_row,
    store_round,
)
from vgiga_sim.evaluate.server import check_options, resolve_models
from vgiga_sim.evaluate.settings import (
    EvalConfig,
    EvaluationError,
    ModelRef,
    check_scenes,
    model_label,
    parse_model_spec,
)
from vgiga_sim.evaluate.workers import round_results
from vgiga_sim.files import atomic_write


def _progress(total: int, enabled: bool) -> Any:
    # rate_noinv: always rounds/s (tqdm would switch to s/round below one round a second).
    return tqdm(total=total, unit="round", desc="clutter removal", disable=not enabled,
                file=sys.stderr, smoothing=0.1,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} "
                           "[{elapsed}<{remaining}, {rate_noinv_fmt}]")



def run_evaluation(config: EvalConfig | dict[str, Any], merge: Sequence[Path] = ()
                   ) -> dict[str, Any]:
    """Run (or resume) the benchmark described by `config`; return the summary dict
    {model label: {"gsr": {"mean", "std", "val"}, "dr": {...}, ...}} also written to
    `out/summary.json` (Table I also shows the runs in the `merge` folders). Raises
    EvaluationError when the run cannot finish; the rounds that did finish stay on disk
    and a rerun with the same config picks up from there."""
    cfg = config if isinstance(config, EvalConfig) else EvalConfig.from_dict(config)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # Recorded by the name it resolves to, so that a rerun compares object sets, not
    # defaults (the default changed from the procedural sets to the household ones).
    cfg.object_set = check_scenes(cfg)
    check_resume(cfg, out)
    models = resolve_models(cfg)
    check_options(cfg, models, [cfg.detect_options()])
    atomic_write(out / "config.json", json.dumps(cfg.to_dict(), indent=2))

    figure_seed, figure_round = cfg.seeds[0], 0
    tasks = []
    for model in models:
        for seed in cfg.seeds:
            for r in range(cfg.rounds):
                done = round_path(out, model.label, seed, r)
                if done.exists():
                    check_round_version(done, model, out)
                    continue
                capture = (seed, r) == (figure_seed, figure_round) and cfg.figure_steps > 0
                tasks.append((model, seed, r, capture))

    failures: list[dict[str, Any]] = []
    failed_in_a_row = 0
    bar = _progress(len(tasks), cfg.progress)

    def log(message: str) -> None:
        bar.write(f"vgiga evaluate: {message}", file=sys.stderr)

    try:
        # Closed explicitly so that an abort stops the workers now, not when the
        # traceback is collected.
        with closing(round_results(cfg, tasks, log)) as results:
            for result in results:
                if result["status"] == "ok":
                    store_round(out, result["record"], result["snapshots"])
                    failed_in_a_row = 0
                    bar.update(1)
                    continue
                failures.append(result)
                append_lines(out / "failures.jsonl", [json.dumps(result)])
                if result["status"] == "fatal":
                    raise EvaluationError(f"the server refused a request ({result['error']}); "
                                          "finished rounds are kept")
                failed_in_a_row += 1
                if failed_in_a_row >= cfg.max_failed_rounds:
                    raise EvaluationError(
                        f"{failed_in_a_row} rounds in a row could not reach the server (last: "
                        f"{result['error']}); finished rounds are kept in {out}, rerun the same "
                        "command to resume")
    finally:
        bar.close()
        summary = finish(out, cfg, models, merge)
    if failures:
        summary_failed = {f"{f['model']} seed {f['seed']} round {f['round']}": f["error"]
                          for f in failures}
        raise EvaluationError(f"{len(failures)} rounds failed and will be retried on the next "
                              f"run: {summary_failed}")
    return summary


def summarize(out: Path, cfg: EvalConfig, models: list[ModelRef]) -> dict[str, Any]:
    """Summary per model from the round files: GSR/DR per seed, mean ± population std."""
    summary: dict[str, Any] = {}
    for model in models:
        recs = load_rounds(out, model.label, cfg)
        per_seed: dict[int, list[metrics.RoundTally]] = {}
        for (seed, _), rec in sorted(recs.items()):
            per_seed.setdefault(seed, []).append(
                metrics.RoundTally(rec["objects"], rec["attempts"], rec["successes"]))
        if not per_seed:
            continue
        s = metrics.seed_summary(per_seed)
        ends: dict[str, int] = {}
        for rec in recs.values():
            ends[rec["end"]] = ends.get(rec["end"], 0) + 1
        s["per_seed"] = {
            str(seed): {"rounds": len(ts), "attempts": sum(t.attempts for t in ts),
                        "successes": sum(t.successes for t in ts),
                        "objects": sum(t.objects for t in ts)}
            for seed, ts in per_seed.items()}
        s["missing_rounds"] = len(cfg.seeds) * cfg.rounds - len(recs)
        reqs = [q for rec in recs.values() for q in rec["requests"]]
        s["versions"] = sorted({q["model_version"] for q in reqs})
        s["latency_ms_mean"] = float(np.mean([q["latency_ms"] for q in reqs])) if reqs else 0.0
        s["requests"] = len(reqs)
        s["round_seconds_mean"] = float(np.mean([rec["seconds"] for rec in recs.values()]))
        s["end_reasons"] = dict(sorted(ends.items()))
        s["per_object"] = per_object(recs.values())
        summary[model.label] = s
    return summary


def per_object(recs: Iterable[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Grasp attempts and successes per object aimed at (the object nearest the grasp
    centre; "(none)" when nothing was within 5 cm), over the steps that record it (rounds
    run before the harness recorded targets have none)."""
    tally: dict[str, dict[str, int]] = {}
    for rec in recs:
        for step in rec["steps"]:
            if "target" not in step:
                continue
            t = tally.setdefault(step["target"] or "(none)", {"attempts": 0, "successes": 0})
            t["attempts"] += 1
            t["successes"] += int(step["success"])
    return dict(sorted(tally.items()))


def finish(out: Path, cfg: EvalConfig, models: list[ModelRef], merge: Sequence[Path] = ()
           ) -> dict[str, Any]:
    """Rewrite the logs in (model, seed, round) order, the summary, table and report (whose
    Table I also shows the runs in the `merge` folders)."""
    object_set = check_scenes(cfg)
    grasp_lines: list[str] = []
    rows: list[dict[str, Any]] = []
    for model in models:
        for _, rec in sorted(load_rounds(out, model.label, cfg).items()):
            grasp_lines += grasp_log_lines(rec)
            rows.append(round_row(rec))
    atomic_write(out / "grasps.jsonl", "".join(line + "\n" for line in grasp_lines))
    atomic_write(out / "rounds.csv", csv_text(rows, header=True))
    summary = summarize(out, cfg, models)
    for s in summary.values():
        s.update(scene=cfg.scene, object_set=object_set, noise=cfg.noise)
    atomic_write(out / "summary.json", json.dumps(summary, indent=2))
    if summary:
        report.write_table(out, merge)
    report.write_report(out, merge)
    return summary


def rebuild_report(cfg: EvalConfig, merge: Sequence[Path] = ()) -> dict[str, Any]:
    """Summary, logs, table and report from the round files under `cfg.out`, without a
    server: the models are the folders under rounds/ (in `cfg.models` order if given).
    Table I also shows the runs in the `merge` folders (e.g. the other scene kind)."""
    out = Path(cfg.out)
    saved = out / "config.json"
    if saved.exists():
        old = json.loads(saved.read_text())
        cfg = EvalConfig.from_dict({**old, "out": cfg.out, "models": cfg.models or old["models"]})
    if cfg.models:
        models = [ModelRef(*parse_model_spec(m), model_label(*parse_model_spec(m)))
                  for m in cfg.models]
    else:
        models = [ModelRef(p.name, None, p.name) for p in sorted((out / "rounds").glob("*"))
                  if p.is_dir()]
    if not models:
        raise EvaluationError(f"no finished rounds under {out / 'rounds'}")
    return finish(out, cfg, models, merge)


def format_summary(summary: dict[str, Any]) -> str:
    """One line per model: GSR and DR mean ± std over seeds."""
    lines = []
    for label, s in summary.items():
        lines.append(f"{label}: GSR {s['gsr']['mean']:.1f} ± {s['gsr']['std']:.1f} %, "
                     f"DR {s['dr']['mean']:.1f} ± {s['dr']['std']:.1f} % "
                     f"({s['rounds']} rounds, {s['attempts']} grasps)")
    return "\n".join(lines)
