"""Shared settings of the evaluation tests (a module name unique across tests/)."""

from __future__ import annotations

import threading
from pathlib import Path

from vgiga_sim import evaluate

# Small, fast requests: a random-initialised model on two CPU cores.
FAST = {"num_samples": 2, "max_grasps": 8, "min_quality": 0.0}


def eval_config(server_url: str, out: Path, **overrides: object) -> dict:
    """A one-seed, one-round evaluation config with fast requests and quick retries."""
    cfg = {"server": server_url, "out": str(out), "rounds": 1, "seeds": [0],
           "progress": False, "retry_initial_s": 0.1, "retry_max_s": 0.5,
           "retry_budget_s": 30.0, "figure_steps": 1, **FAST}
    cfg.update(overrides)
    return cfg


def run_in_thread(cfg: dict) -> tuple[threading.Thread, dict]:
    """Start `run_evaluation(cfg)` in a thread; the dict gets "summary" or "error"."""
    result: dict = {}

    def target() -> None:
        try:
            result["summary"] = evaluate.run_evaluation(cfg)
        except Exception as exc:  # the tests inspect what the run raised
            result["error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t, result
