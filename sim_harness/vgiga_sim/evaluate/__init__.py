"""The clutter-removal benchmark (docs/simulation.md), run against a server through the client.

Protocol, per (model, seed, round): reset the world with a pile or packed scene of 5
objects drawn from a seed derived from (seed, round), so that every model sees the same
scenes; then, while objects remain and fewer than 2 attempts in a row have failed:
render the single side view (docs/simulation.md, 'Cameras and views') with the depth-noise
model (its RNG seeded from (seed, round)), fuse the 40^3 TSDF (the request) and the
120^3 cropped cloud (the
"empty" check), ask the server for grasps (quality >= 0.9 by default, GIGA's qual_th),
execute the top-ranked one with remove=True and allow_contact=True; a round also ends
when the cloud is empty or no grasp comes back. GSR = successes / attempts and
DR = successes / objects present at the start of each round, pooled over the rounds of
one seed; mean ± population std over seeds (docs/simulation.md, 'Clutter-removal benchmark').

Rounds run in this process (one worker), in spawned worker processes (`--workers W`) or
on Ray actors (`--ray ADDRESS`), each worker with its own World and client; results come
back to this process, which alone writes the output folder, so every way gives the same
files.

Output folder (`--out`); every file that is (re)written goes through a temporary name and
a rename, the two logs are appended one whole finished round at a time:
  config.json                the run's config (a rerun must match its protocol keys, and
                             may add seeds, rounds and models but not leave out any it ran)
  rounds/<model>/<seed>-<round>.json   one file per finished round: the source of truth;
                             a rerun skips rounds whose file exists
  grasps.jsonl, rounds.csv   per-grasp log and per-round results, appended as rounds
                             finish and rewritten in (model, seed, round) order at the end
  failures.jsonl             rounds that could not finish (server down or erroring)
  figures/<model>/*.npz      off-screen renders with every returned grasp, for a few steps
  viewer/<model>/<seed>-<round>.json   per detect step the volume sent, every grasp
                             returned, the one executed and its outcome: open it in the
                             server's /viewer (vgiga_sim.viewer_rounds; ~40 kB a step)
  summary.json, table.md, report.md (+ PNGs)

Frames and units: world frame of `vgiga_proto.grid` (metres, z up, quaternions x, y, z, w);
the TSDF goes on the wire with origin (0, 0, 0) and voxel size 0.0075 m, so grasps come
back in the world frame.
"""

from vgiga_sim.evaluate.records import ROUND_CSV_FIELDS, load_rounds, round_path
from vgiga_sim.evaluate.rounds import RoundRunner
from vgiga_sim.evaluate.run import (
    finish,
    format_summary,
    rebuild_report,
    run_evaluation,
    summarize,
)
from vgiga_sim.evaluate.server import (
    FATAL,
    RETRYABLE,
    check_options,
    resolve_models,
    retry_call,
)
from vgiga_sim.evaluate.settings import (
    DEFAULT_SEEDS,
    PROTOCOL_KEYS,
    EvalConfig,
    EvaluationError,
    ModelRef,
    RunSettings,
    check_scenes,
    derive_seed,
    detect_seed,
    model_label,
    noise_seed,
    parse_model_spec,
    scene_seed,
)

__all__ = [
    "DEFAULT_SEEDS", "FATAL", "PROTOCOL_KEYS", "RETRYABLE", "ROUND_CSV_FIELDS", "EvalConfig",
    "EvaluationError", "ModelRef", "RoundRunner", "RunSettings", "check_options",
    "check_scenes", "derive_seed", "detect_seed", "finish", "format_summary", "load_rounds",
    "model_label", "noise_seed", "parse_model_spec", "rebuild_report", "resolve_models",
    "retry_call", "round_path", "run_evaluation", "scene_seed", "summarize",
]
