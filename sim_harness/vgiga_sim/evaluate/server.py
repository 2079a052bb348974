"""Calls to the server outside the rounds' own requests: the retry rule, the model
listing, the check of the detect options."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from vgiga_client import Client, ModelList, errors
from vgiga_sim.evaluate.settings import (
    EvaluationError,
    ModelRef,
    RunSettings,
    model_label,
    parse_model_spec,
)


def retry_call(fn: Callable[[], Any], *, initial_s: float, max_s: float, budget_s: float,
               retryable: tuple[type[BaseException], ...],
               on_retry: Callable[[BaseException, float], None] | None = None,
               sleep: Callable[[float], None] = time.sleep) -> Any:
    """Call `fn`; on a `retryable` error wait initial_s, 2 initial_s, ... (capped at max_s,
    or longer if the server asked for it with Retry-After) and try again until `budget_s`
    seconds have gone, then re-raise the last error."""
    start = time.monotonic()
    delay = initial_s
    while True:
        try:
            return fn()
        except retryable as exc:
            wait = max(delay, getattr(exc, "retry_after", None) or 0.0)
            if time.monotonic() - start + wait > budget_s:
                raise
            if on_retry is not None:
                on_retry(exc, wait)
            sleep(wait)
            delay = min(max_s, delay * 2)


def say_retry(exc: BaseException, delay: float) -> None:
    """Tell the user that a call waits for the server, and for how long."""
    tqdm.write(f"server: {type(exc).__name__}: {exc}; retrying in {delay:g} s",
               file=sys.stderr)


# A server that is down, starting, overloaded, timing out or failing internally is worth
# waiting for; bad requests and unknown models are not (every other client error).
RETRYABLE: tuple[type[errors.VgigaError], ...] = (
    errors.Unavailable, errors.DeadlineExceeded, errors.ServerError)
FATAL = errors.VgigaError




def _models_when_ready(client: Client, names: Sequence[str]) -> ModelList:
    """The server's model listing once it is ready and has loaded the models `names`: a
    server that has just started opens its ports at once and loads its models in the
    background, the default first, and lists the others under `loading` until they are
    in (a not-ready server, or a model still loading, is one worth waiting for)."""
    if not client.ready():
        raise errors.Unavailable("the server is not ready yet (loading its models)",
                                 code="unavailable")
    listing = client.models()
    waiting = [n for n in names if n in listing.loading]
    if waiting:
        raise errors.Unavailable(f"the server is still loading {', '.join(waiting)}",
                                 code="unavailable")
    return listing


def _rejected_note(listing: ModelList, name: str, version: int | None = None) -> str:
    why = [f"version {r.version}: {r.reason}" for r in listing.rejected
           if r.name == name and version in (None, r.version)]
    return f" (rejected on the server: {'; '.join(why)})" if why else ""


def resolve_models(cfg: RunSettings) -> list[ModelRef]:
    """Check the requested models against the server (waiting for it to come up and to
    load them) and name the default model when none was given."""
    names = [parse_model_spec(spec)[0] for spec in cfg.models]
    with Client(cfg.server, transport=cfg.transport, timeout=cfg.request_timeout_s) as client:
        listing = retry_call(lambda: _models_when_ready(client, names),
                             initial_s=cfg.retry_initial_s, max_s=cfg.retry_max_s,
                             budget_s=cfg.retry_budget_s, retryable=RETRYABLE,
                             on_retry=say_retry)
    available = {m.name: m for m in listing.models}
    specs = cfg.models or [listing.default_model]
    refs = []
    for spec in specs:
        name, version = parse_model_spec(spec)
        if name not in available:
            raise EvaluationError(f"the server has no model {name!r}; it serves: "
                                  f"{', '.join(sorted(available)) or 'nothing'}"
                                  + _rejected_note(listing, name))
        versions = [v.version for v in available[name].versions]
        if version is not None and version not in versions:
            raise EvaluationError(f"model {name!r} has no version {version}; the server has "
                                  f"{versions}" + _rejected_note(listing, name, version))
        serving = version if version is not None else max(versions, default=None)
        digest = next((v.digest for v in available[name].versions if v.version == serving),
                      None)
        refs.append(ModelRef(name, version, model_label(name, version), serving, digest))
    labels = [r.label for r in refs]
    if len(set(labels)) != len(labels):
        raise EvaluationError(f"a model is listed twice: {labels}")
    return refs


def check_options(cfg: RunSettings, models: list[ModelRef],
                  option_sets: Sequence[dict[str, Any]]) -> None:
    """Ask the server, once per model and set of detect options, whether it takes them,
    on an empty grid (nothing observed: no grasp centres, so no work), so that a value it
    refuses (num_samples over its range, say) is one clear error before any scene is built
    or simulated, not a failure after minutes of ground truth or rounds."""
    empty = np.zeros((40, 40, 40), np.float32)
    with Client(cfg.server, transport=cfg.transport, timeout=cfg.request_timeout_s) as client:
        for model in models:
            for options in option_sets:
                try:
                    retry_call(lambda m=model, o=options: client.detect(
                        empty, model=m.name, version=m.version, seed=0, **{"max_grasps": 1, **o}),
                        initial_s=cfg.retry_initial_s, max_s=cfg.retry_max_s,
                        budget_s=cfg.retry_budget_s, retryable=RETRYABLE)
                except errors.InvalidRequest as exc:
                    given = ", ".join(f"{k} {v}" for k, v in options.items())
                    raise EvaluationError(f"the server refuses the detect options ({given}) "
                                          f"for {model.label}: {exc}") from None
