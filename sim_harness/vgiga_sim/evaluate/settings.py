"""What an evaluation run is: its settings, the models it names, the seeds of its scenes."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Self

import numpy as np

from vgiga_sim import camera, noise
from vgiga_sim.objects import get_object_set
from vgiga_sim.scenes import get_scene_kind

DEFAULT_SEEDS = (0, 1, 2, 3, 4)
# Keys that define what a round means: a rerun into the same --out must not change them,
# or old and new rounds would be averaged together.
PROTOCOL_KEYS = ("scene", "object_set", "noise", "num_objects", "max_consecutive_failures",
                 "num_samples", "max_grasps", "min_quality", "temperature", "view", "input")
# What runs made before a key existed did, for resuming them.
PROTOCOL_BEFORE = {"view": "side", "input": "tsdf"}
INPUTS = ("tsdf", "depth")


class EvaluationError(RuntimeError):
    """The evaluation cannot go on (bad config, unknown model, server gone for good)."""


@dataclass
class RunSettings:
    """What every benchmark run against a server shares: where the server is, which
    models, which scenes and observations, the detect options (None = the server's
    default) and how long to wait for a server that is down (seconds)."""

    server: str
    out: str
    transport: str = "rest"
    scene: str = "pile"
    object_set: str | None = None
    models: list[str] = field(default_factory=list)
    noise: str = "dex"
    num_objects: int = 5
    num_samples: int | None = None
    min_quality: float | None = None
    temperature: float | None = None
    request_timeout_s: float = 60.0
    retry_initial_s: float = 0.5
    retry_max_s: float = 8.0
    retry_budget_s: float = 60.0
    progress: bool = True

    def __post_init__(self) -> None:
        if self.transport not in ("rest", "grpc"):
            raise ValueError(f"transport must be 'rest' or 'grpc', got {self.transport!r}")
        if self.num_objects < 1:
            raise ValueError(f"num_objects must be >= 1, got {self.num_objects}")
        if self.temperature is not None and self.temperature < 0:
            raise ValueError(f"temperature must be >= 0, got {self.temperature}")
        if self.noise not in ("none", *noise.NOISE_MODELS):
            raise ValueError(f"unknown depth noise {self.noise!r}; choose one of "
                             f"{', '.join(['none', *noise.NOISE_MODELS])}")
        for spec in self.models:
            parse_model_spec(spec)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        """Build from a dict; unknown keys fail with the list of known ones."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} keys {unknown}; known: {sorted(known)}")
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class EvalConfig(RunSettings):
    """A clutter-removal run; saved as `out/config.json`. `models` holds "NAME" or
    "NAME:VERSION" entries (empty = the server's default model); `object_set` None = the
    scene kind's test set. A run stops after `max_failed_rounds` rounds in a row could
    not reach the server."""

    # GIGA's paper command runs with --force --best (docs/simulation.md): the best grasp of quality
    # >= 0.9, or, when there is none, the best one >= 0.5. Both pick the top-ranked grasp
    # if its quality is >= 0.5, so asking the server for min_quality 0.5 and executing
    # the first grasp is the same protocol.
    min_quality: float | None = 0.5
    rounds: int = 100
    seeds: list[int] = field(default_factory=lambda: list(DEFAULT_SEEDS))
    workers: int = 1
    max_consecutive_failures: int = 2
    max_grasps: int | None = None
    figure_steps: int = 3
    max_failed_rounds: int = 3
    ray_address: str | None = None  # run rounds on Ray actors ("local": a private instance)
    view: str = "side"  # camera.VIEW_KINDS: the side view, one cap view, or several fused
    input: str = "tsdf"  # what the harness sends: its fused TSDF, or the depth images

    def detect_options(self) -> dict[str, Any]:
        """The detect request's options this run sets (the rest: the server's defaults)."""
        return {k: getattr(self, k) for k in ("num_samples", "max_grasps", "min_quality",
                                              "temperature") if getattr(self, k) is not None}

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {self.rounds}")
        if not self.seeds:
            raise ValueError("at least one seed is needed")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds repeat: {self.seeds}")
        if any(seed < 0 for seed in self.seeds):
            raise ValueError(f"seeds must be >= 0, got {self.seeds}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.max_consecutive_failures < 1:
            raise ValueError("max_consecutive_failures must be >= 1")
        if self.view not in camera.VIEW_KINDS:
            raise ValueError(f"unknown view {self.view!r}; known: {', '.join(camera.VIEW_KINDS)}")
        if self.input not in INPUTS:
            raise ValueError(f"input must be one of {', '.join(INPUTS)}, got {self.input!r}")


@dataclass(frozen=True)
class ModelRef:
    """A model to evaluate: server name, pinned version (None = latest), and the label
    used for its folder and table row."""

    name: str
    version: int | None
    label: str
    serving: int | None = None  # the version the server answers with (pinned or latest)
    digest: str | None = None  # that version's checkpoint digest, as the server lists it


def parse_model_spec(spec: str) -> tuple[str, int | None]:
    """"NAME" or "NAME:VERSION" -> (name, version or None)."""
    name, sep, version = spec.partition(":")
    if not name or (sep and not version.isdigit()):
        raise ValueError(f"model must be NAME or NAME:VERSION (VERSION an integer), got {spec!r}")
    return name, (int(version) if sep else None)


def model_label(name: str, version: int | None) -> str:
    return name if version is None else f"{name}-v{version}"


# --------------------------------------------------------------------------- seeds


def derive_seed(*keys: int) -> int:
    """A 31-bit seed from a tuple of non-negative integers (numpy SeedSequence hashing),
    stable across runs, platforms and worker counts."""
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0] >> 1)


def scene_seed(seed: int, round_id: int) -> int:
    """Seed of the scene of round `round_id` under run seed `seed` (same for every model)."""
    return derive_seed(seed, round_id, 0)


def noise_seed(seed: int, round_id: int) -> int:
    """Seed of the depth-noise RNG of a round (same first observation for every model)."""
    return derive_seed(seed, round_id, 1)


def view_seed(seed: int, round_id: int) -> int:
    """Seed of a round's camera draws (`--view random|multi`; same cameras for every model)."""
    return derive_seed(seed, round_id, 3)


def detect_seed(seed: int, round_id: int, step: int) -> int:
    """Seed sent with the detect request of one step: same request, same answer."""
    return derive_seed(seed, round_id, 2, step)



def check_scenes(cfg: RunSettings) -> str:
    """The object set the scenes draw from (the kind's test set by default); a clear error
    for an unknown scene kind or object set, before any server call."""
    try:
        object_set = get_scene_kind(cfg.scene).object_set(cfg.object_set)
        get_object_set(object_set)
    except KeyError as exc:
        raise EvaluationError(exc.args[0]) from None
    return object_set
