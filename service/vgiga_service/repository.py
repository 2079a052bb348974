"""The model repository: every version of every model under `models/<name>/<version>/`.

A version is served only after it loaded, warmed and passed `verify()`. The set of
served versions is an immutable snapshot that a reload replaces in one assignment, so a
request that resolved its version before a swap keeps its reference and finishes on it
(Python's reference counting keeps the old model alive until the last such request
ends), and a request that arrives after the swap sees only the new set. A checkpoint
that fails to load or verify is logged and reported, and whatever served before keeps
serving.

Every model has its own lock: a reload of one model (which may wait for its load check's
deadline, `vgiga_service.loadguard`) never holds up another's. Version folders are named
exactly `[1-9][0-9]*`; any other folder in a model folder is skipped with a warning
naming it (`05` would otherwise shadow `5`), and a version that was rejected is
remembered with its reason (on `/models`, in the log and the
`vgiga_model_version_rejected` metric) until its files change.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from vgiga.grasps import DetectParams, DetectResult, TsdfVolume
from vgiga_service.errors import ErrorKind, ServiceError

log = logging.getLogger("vgiga.service.repository")

DEFAULT_FILE = "default"  # models/default: the default model's name, one line
VERSION_DIR = re.compile(r"[1-9][0-9]*")  # ASCII digits, no leading zero


@runtime_checkable
class ServedModel(Protocol):
    """What the service needs of a loaded model version, whatever its family: the loader
    (`vgiga.checkpoint.load_model_version` for the vgiga families) returns one, the
    repository checks it with `verify()` before serving it, the engine calls `detect` /
    `detect_batch`, and the model endpoints describe it. Another model family is served
    by a loader that returns an object with these members."""

    @property
    def digest(self) -> str:
        """sha256 of the weights: names exactly what answered."""
        ...

    @property
    def predicts_width(self) -> bool: ...

    @property
    def stochastic(self) -> bool:
        """Whether `num_samples` and `temperature` change its answer."""
        ...

    @property
    def card(self) -> Mapping[str, Any]:
        """The model card; its "name" must be the model's folder name."""
        ...

    @property
    def config(self) -> Mapping[str, Any]: ...

    def verify(self) -> None:
        """Warm up and check itself; raise (the loader's checkpoint error) if unfit."""
        ...

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> DetectResult:
        """Ranked grasps for one grid. `max_samples`: raise `vgiga.inference.WorkLimitError`
        before any work when the request would decode more grasp samples; `cancelled`:
        asked now and then, stop with `vgiga.inference.CancelledError` when it says true."""
        ...

    def detect_batch(self, items: Sequence[tuple[TsdfVolume, DetectParams]],
                     max_samples: int | None = None,
                     cancelled: Callable[[], bool] | None = None) -> list[DetectResult]:
        """`detect` of several grids at once; each result equals its `detect`."""
        ...


@dataclass(frozen=True)
class LoadedVersion:
    """One verified model version and the files it was loaded from."""

    name: str
    version: int
    model: ServedModel
    path: Path
    fingerprint: tuple
    loaded_at: float

    @property
    def digest(self) -> str:
        return str(self.model.digest)

    def describe(self) -> dict:
        m = self.model
        return {"version": self.version, "digest": self.digest,
                "predicts_width": bool(m.predicts_width), "stochastic": bool(m.stochastic),
                "card": dict(m.card), "config": dict(m.config)}


@dataclass(frozen=True)
class Change:
    """What a (re)load did to one version: loaded, reloaded, unchanged, removed, rejected."""

    name: str
    version: int
    status: str
    reason: str = ""

    def to_json(self) -> dict:
        out = {"version": self.version, "status": self.status}
        if self.reason:
            out["reason"] = self.reason
        return out


def _fingerprint(path: Path) -> tuple:
    """Name, size and mtime of every file in a version folder: a changed file reloads it."""
    entries = []
    for p in sorted(path.rglob("*")):
        if p.is_file():
            st = p.stat()
            entries.append((str(p.relative_to(path)), st.st_size, st.st_mtime_ns))
    return tuple(entries)


def _fingerprint_or_none(path: Path) -> tuple | None:
    try:
        return _fingerprint(path)
    except OSError:
        return None


def guarded_loader(limits: Any = None) -> Callable[[Path], ServedModel]:
    """The server's loader: the static checks (files, config ranges, header shapes against
    a meta-device model, parameter limit, digest) run here; then the version is loaded
    and verified in a child process under `limits` (a `loadguard.LoadLimits`: deadline
    and memory bound), and only then loaded here."""
    from vgiga.checkpoint import check_version_dir, load_model_version
    from vgiga_service.loadguard import LoadLimits, check_in_child

    limits = limits or LoadLimits()

    def load(path: Path) -> ServedModel:
        check_version_dir(path, strict_files=True)  # here, cheap: no tensor, no model
        check_in_child(path, limits)
        return load_model_version(path, strict_files=True)

    return load


def _default_loader(limits: Any = None) -> tuple[Callable[[Path], ServedModel],
                                                 tuple[type[Exception], ...]]:
    from vgiga.checkpoint import CheckpointError
    from vgiga_service.loadguard import LoadRefusedError

    return guarded_loader(limits), (CheckpointError, LoadRefusedError)


class ModelRepository:
    """Loads and serves the versions found under `root`.

    `default_model`: the configured default (`VGIGA_DEFAULT_MODEL`), else the name in
    `root/default`, else the only model in the repository. `load_limits`: the deadline
    and memory bound of the default loader's check (`loadguard.LoadLimits`).
    """

    def __init__(
        self,
        root: Path,
        default_model: str | None = None,
        loader: Callable[[Path], ServedModel] | None = None,
        checkpoint_error: type[Exception] | tuple[type[Exception], ...] | None = None,
        load_limits: Any = None,
    ) -> None:
        self.root = Path(root)
        if loader is None:
            loader, checkpoint_error = _default_loader(load_limits)
        self._loader = loader
        self._checkpoint_error = checkpoint_error or Exception
        self._configured_default = default_model
        self._snapshot: dict[str, dict[int, LoadedVersion]] = {}
        # (name, version) -> (fingerprint of the rejected files, the rejection)
        self._rejected: dict[tuple[str, int], tuple[tuple | None, Change]] = {}
        self._skipped: dict[str, list[str]] = {}
        self._locks: dict[str, threading.Lock] = {}  # one reload per model at a time
        self._locks_guard = threading.Lock()
        self._swap_lock = threading.Lock()  # the snapshot's read-modify-write; never slow
        # models the start-up load has still to go through (`expect_loading`): a request
        # for one is "retry soon", not "no such model"
        self._pending: frozenset[str] = frozenset()

    def _lock(self, name: str) -> threading.Lock:
        with self._locks_guard:
            return self._locks.setdefault(name, threading.Lock())

    # --- scanning -----------------------------------------------------------------------

    def model_names(self) -> list[str]:
        """Model folders on disk (not hidden, holding at least one integer version)."""
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir()
                      if p.is_dir() and not p.name.startswith(".") and self._version_dirs(p))

    @staticmethod
    def _version_dirs(model_dir: Path, skipped: list[str] | None = None) -> dict[int, Path]:
        """Version folders `[1-9][0-9]*` of `model_dir`; other non-hidden folders are
        appended to `skipped`. Hidden folders are versions being written (copy to .tmp,
        then rename)."""
        out = {}
        try:
            entries = sorted(model_dir.iterdir(), key=lambda p: p.name)
        except OSError:
            return out
        for p in entries:
            if p.name.startswith(".") or not p.is_dir():
                continue
            if VERSION_DIR.fullmatch(p.name):
                out[int(p.name)] = p
            elif skipped is not None:
                skipped.append(p.name)
        return out

    def _scan(self, name: str) -> dict[int, Path]:
        """The version folders of model `name`, warning once about each folder skipped."""
        skipped: list[str] = []
        model_dir = self.root / name
        found = self._version_dirs(model_dir, skipped) if model_dir.is_dir() else {}
        for folder in skipped:
            if folder not in self._skipped.get(name, []):
                log.warning("model %s: skipping the folder %r in %s: version folders are "
                            "named 1, 2, 3, ... (digits 0-9, no leading zero)", name, folder,
                            model_dir)
        self._skipped[name] = skipped
        return found

    @property
    def default_model(self) -> str | None:
        if self._configured_default:
            return self._configured_default
        f = self.root / DEFAULT_FILE
        if f.is_file():
            name = f.read_text().strip()
            if name:
                return name
        names = sorted(set(self.model_names()) | set(self._snapshot))
        return names[0] if len(names) == 1 else None

    def check_default(self) -> None:
        """Refuse a configuration whose default model cannot be chosen. A default that is
        not in the repository (yet) is not refused: the server runs not ready until it is
        there and loaded (a volume filled after the pods start), see `not_ready_reason`."""
        names = self.model_names()
        default = self.default_model
        if default is None and len(names) > 1:
            raise ValueError(f"the repository {self.root} holds several models ({', '.join(names)})"
                             "; choose one with --default-model / VGIGA_DEFAULT_MODEL or a "
                             f"'{DEFAULT_FILE}' file")

    def not_ready_reason(self) -> str | None:
        """Why `ready` is false, in words for /readyz and the log; None when ready."""
        if self.ready:
            return None
        default = self.default_model
        names = self.model_names()
        if default is None:
            return (f"no model in the repository {self.root}" if not names else
                    "several models and no default (--default-model / VGIGA_DEFAULT_MODEL or "
                    f"a '{DEFAULT_FILE}' file)")
        if default not in names:
            return (f"the default model {default!r} is not in the repository {self.root} "
                    f"(found: {', '.join(names) or 'none'})")
        return (f"the default model {default!r} has no verified version loaded (each was "
                "rejected: see the log, or reload it for the reasons)")

    # --- loading ------------------------------------------------------------------------

    def expect_loading(self, names: Iterable[str]) -> None:
        """Mark models the caller is about to load one after another (the server's start-up
        load): until its `reload` ends, a model among them that serves nothing yet is
        listed as loading, and a request for it is UNAVAILABLE (retry) rather than
        NOT_FOUND."""
        with self._swap_lock:
            self._pending = frozenset(names)

    def loading(self) -> list[str]:
        """Models on their way in: marked by `expect_loading`, not yet through `reload`."""
        return sorted(self._pending - set(self._snapshot))

    def load_all(self) -> list[Change]:
        """(Re)scan every model; used at start-up and on SIGHUP."""
        changes: list[Change] = []
        for name in sorted(set(self.model_names()) | set(self._snapshot)):
            changes += self.reload(name)
        return changes

    def reload(self, name: str) -> list[Change]:
        """Rescan `root/name/`: load and verify new or changed versions, drop vanished ones.

        A version that fails keeps its previous copy serving (if it had one). A version
        rejected before whose files did not change is not checked again.
        """
        model_dir = self.root / name
        on_disk_now = model_dir.is_dir() and self._version_dirs(model_dir)
        if name not in self._snapshot and not on_disk_now:
            raise ServiceError(ErrorKind.NOT_FOUND, f"model {name!r} is not in the repository "
                               f"(found: {', '.join(self.model_names()) or 'none'})",
                               field="model")
        with self._lock(name):
            current = self._snapshot.get(name, {})
            on_disk = self._scan(name)
            new_versions: dict[int, LoadedVersion] = {}
            changes: list[Change] = []
            for version in sorted(on_disk):
                change, loaded = self._reload_version(name, version, on_disk[version],
                                                      current.get(version))
                changes.append(change)
                if loaded is not None:
                    new_versions[version] = loaded
            for version in sorted(set(current) - set(on_disk)):
                changes.append(Change(name, version, "removed"))
                log.info("model %s version %d removed (folder gone)", name, version)
            for key in [k for k in self._rejected if k[0] == name and k[1] not in on_disk]:
                del self._rejected[key]
            with self._swap_lock:
                snapshot = dict(self._snapshot)
                if new_versions:
                    snapshot[name] = new_versions
                else:
                    snapshot.pop(name, None)
                self._snapshot = snapshot  # the atomic swap
                self._pending = self._pending - {name}
            return changes

    def _reload_version(self, name: str, version: int, path: Path, old: LoadedVersion | None
                        ) -> tuple[Change, LoadedVersion | None]:
        """One version folder: (what happened, the version that serves it now or None)."""
        fp = _fingerprint_or_none(path)
        if old is not None and old.fingerprint == fp:
            return Change(name, version, "unchanged"), old
        seen = self._rejected.get((name, version))
        if seen is not None and fp is not None and seen[0] == fp:
            return seen[1], old  # the same files as when they were refused
        try:
            if fp is None:
                raise self._error(f"{path}: the folder cannot be read")
            loaded = self._load(name, version, path, fp)
        except Exception as exc:  # any failure must leave serving intact
            reason = self._reason(exc)
            log.error("model %s version %d at %s rejected: %s", name, version, path, reason)
            change = Change(name, version, "rejected", reason)
            self._rejected[(name, version)] = (fp, change)
            return change, old
        self._rejected.pop((name, version), None)
        log.info("model %s version %d loaded from %s (digest %s)", name, version, path,
                 loaded.digest)
        return Change(name, version, "reloaded" if old else "loaded"), loaded

    def _error(self, message: str) -> Exception:
        cls = self._checkpoint_error
        return (cls[0] if isinstance(cls, tuple) else cls)(message)

    def rejected(self) -> list[Change]:
        """The versions on disk whose last check refused them (with the reason)."""
        return [c for _, c in sorted(self._rejected.values(),
                                     key=lambda e: (e[1].name, e[1].version))]

    def skipped(self) -> dict[str, list[str]]:
        """Per model, the folders that are not version folders (by name)."""
        return {k: list(v) for k, v in self._skipped.items() if v}

    def _load(self, name: str, version: int, path: Path, fp: tuple) -> LoadedVersion:
        model = self._loader(path)
        # A version copied in from another model would change what `name` answers (the
        # width field, the grasps) under clients that never asked for another model.
        exported_as = (getattr(model, "card", None) or {}).get("name", name)
        if exported_as != name:
            raise self._error(
                f"its model card says it is a version of model {exported_as!r}, but it lies "
                f"in {name}/{version}; export it for this model (vgiga export RUN --repo "
                f"MODELS --name {name} --version {version})")
        model.verify()
        # A file replaced while we were loading would make what we hold differ from disk.
        if _fingerprint(path) != fp:
            raise self._error("files changed while loading; write versions to a "
                                         "hidden folder and rename it into place")
        return LoadedVersion(name, version, model, path, fp, time.time())

    def _reason(self, exc: Exception) -> str:
        if isinstance(exc, self._checkpoint_error):
            return str(exc)
        return f"{type(exc).__name__}: {exc}"

    # --- serving ------------------------------------------------------------------------

    def resolve(self, name: str | None, version: int | None) -> LoadedVersion:
        """The loaded version a request asks for (default model, latest version)."""
        snapshot = self._snapshot
        if name is None:
            name = self.default_model
            if name is None and not snapshot:
                raise ServiceError(ErrorKind.UNAVAILABLE, "no model is loaded (the server is "
                                   "not ready: GET /readyz)", retry_after=5.0)
            if name is None:
                raise ServiceError(ErrorKind.INVALID_ARGUMENT, "model: required, the server has "
                                   "no default model", field="model")
            if not snapshot.get(name):
                raise ServiceError(ErrorKind.UNAVAILABLE, f"the default model {name!r} is not "
                                   "loaded (the server is not ready: GET /readyz)",
                                   retry_after=5.0)
        versions = snapshot.get(name)
        if not versions:
            raise self._not_loaded(name, snapshot)
        if version is None:
            return versions[max(versions)]
        if version not in versions:
            known = ", ".join(str(v) for v in sorted(versions))
            raise ServiceError(ErrorKind.NOT_FOUND, f"model {name!r} has no version {version} "
                               f"(loaded versions: {known})", field="version")
        return versions[version]

    def _not_loaded(self, name: str, snapshot: Mapping[str, Any]) -> ServiceError:
        """A request for a model that serves nothing: still loading (retry), else unknown."""
        if name in self._pending:
            return ServiceError(ErrorKind.UNAVAILABLE, f"model {name!r} is still loading (the "
                                "server loads its models one after another after it starts; "
                                "GET /models lists it under loading)", retry_after=5.0)
        known = ", ".join(sorted(snapshot)) or "none"
        return ServiceError(ErrorKind.NOT_FOUND, f"model {name!r} is not loaded (loaded "
                            f"models: {known})", field="model")

    @property
    def ready(self) -> bool:
        """A default model is loaded and verified (or, with no default, any model)."""
        snapshot = self._snapshot
        default = self.default_model
        return bool(snapshot.get(default)) if default else bool(snapshot)

    def loaded(self) -> dict[str, dict[int, LoadedVersion]]:
        return self._snapshot

    def describe_model(self, name: str) -> dict:
        snapshot = self._snapshot
        versions = snapshot.get(name)
        if not versions:
            raise self._not_loaded(name, snapshot)
        return {"name": name, "latest_version": max(versions),
                "is_default": name == self.default_model,
                "versions": [versions[v].describe() for v in sorted(versions)]}

    def describe(self) -> dict:
        return {"default_model": self.default_model,
                "models": [self.describe_model(n) for n in sorted(self._snapshot)],
                "loading": self.loading(),
                "rejected": [{"name": c.name, "version": c.version, "reason": c.reason}
                             for c in self.rejected()],
                "skipped_folders": [{"name": n, "folder": f}
                                    for n, fs in sorted(self.skipped().items()) for f in fs]}
