"""In-process checks of the contract table, settings, repository rules and batching."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from serverproc import write_version

from vgiga.grasps import DetectParams, TsdfVolume
from vgiga_service.contract import FIELDS, parse_fields, request_json_schema
from vgiga_service.engine import InferenceEngine
from vgiga_service.errors import ErrorKind, ServiceError
from vgiga_service.repository import ModelRepository
from vgiga_service.settings import Settings


def test_request_schema_is_the_field_table() -> None:
    schema = request_json_schema()
    assert set(schema["properties"]) == {"tsdf", *FIELDS}
    assert schema["properties"]["max_grasps"]["maximum"] == FIELDS["max_grasps"].hi
    assert schema["properties"]["voxel_size"]["exclusiveMinimum"] == 0.0


@pytest.mark.parametrize(("raw", "from_text", "message"), [
    ({"max_grasps": "3"}, False, "max_grasps: must be an integer, got '3'"),
    ({"max_grasps": True}, False, "max_grasps: must be an integer, got True"),
    ({"max_grasps": "3.5"}, True, "max_grasps: must be an integer, got '3.5'"),
    ({"min_quality": "nan"}, True, "min_quality: must be finite, got nan"),
    ({"include_mesh": "maybe"}, True, "include_mesh: must be true or false, got 'maybe'"),
    ({"origin": "1,2"}, True, "origin: must be 3 numbers (x, y, z), got ['1', '2']"),
    ({"nope": 1}, False, "nope: unknown field; known fields: tsdf, origin,"),
    ({"seed": 2**63}, False, "seed: must be <= 9223372036854775807, got"),
    ({"version": "2147483648"}, True, "version: must be <= 2147483647, got"),
])
def test_field_errors_name_the_field(raw: dict, from_text: bool, message: str) -> None:
    with pytest.raises(ServiceError) as e:
        parse_fields(raw, from_text=from_text)
    assert e.value.kind is ErrorKind.INVALID_ARGUMENT
    assert e.value.message.startswith(message)


def test_query_strings_and_json_values_mean_the_same() -> None:
    text = parse_fields({"origin": "1,2,3", "max_grasps": "5", "include_mesh": "true",
                         "min_quality": "0.25"}, from_text=True)
    native = parse_fields({"origin": [1, 2, 3], "max_grasps": 5, "include_mesh": True,
                           "min_quality": 0.25}, from_text=False)
    assert text == native == {"origin": (1.0, 2.0, 3.0), "max_grasps": 5,
                              "include_mesh": True, "min_quality": 0.25}


def test_settings_from_environment_and_flags() -> None:
    s = Settings.from_env({"VGIGA_HTTP_PORT": "9000", "VGIGA_MODELS": "/m",
                           "VGIGA_BATCH_DELAY_MS": "2.5"}, grpc_port=7000, http_port=None)
    assert (s.http_port, s.grpc_port, s.models, s.batch_delay_ms) == (9000, 7000, Path("/m"),
                                                                      2.5)
    with pytest.raises(ValueError, match="VGIGA_WORKERS='x' is not an integer"):
        Settings.from_env({"VGIGA_WORKERS": "x"})


def test_default_model_rules(tmp_path: Path) -> None:
    for name in ("a", "b"):
        (tmp_path / name / "1").mkdir(parents=True)
    repo = ModelRepository(tmp_path, loader=lambda p: None)
    with pytest.raises(ValueError, match="several models"):
        repo.check_default()
    (tmp_path / "default").write_text("b\n")
    assert repo.default_model == "b"
    repo.check_default()
    # a default that is not there (yet) is not an error: the server runs not ready
    missing = ModelRepository(tmp_path, "c", loader=lambda p: None)
    missing.check_default()
    assert not missing.ready
    assert "default model 'c' is not in the repository" in missing.not_ready_reason()
    assert "found: a, b" in missing.not_ready_reason()
    (tmp_path / "b" / ".incoming-2").mkdir()  # hidden: a version still being written
    (tmp_path / "b" / "notes").mkdir()  # not an integer: not a version
    assert sorted(ModelRepository._version_dirs(tmp_path / "b")) == [1]


class _SlowModel:
    """Records how the engine called it; detect_batch of the real model is exercised by the
    server tests, this checks only the engine's grouping and deadlines."""

    def __init__(self) -> None:
        self.calls: list[int] = []
        self.gate = threading.Event()
        self.computing = threading.Event()  # set when a detect starts (the worker is busy)

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> str:
        self.computing.set()
        self.gate.wait(5)
        self.calls.append(1)
        return f"r{params.seed}"

    def detect_batch(self, items: list, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> list[str]:
        self.calls.append(len(items))
        return [f"r{p.seed}" for _, p in items]


class _ThreadCountModel:
    """Answers with the torch thread count of the thread that ran it."""

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> int:
        import torch

        return torch.get_num_threads()


def test_engine_workers_keep_the_thread_count_they_started_with() -> None:
    """A worker takes torch's thread count at start: the process setting lowered later
    for a moment (as a detect's encoder does beside the noise lane) does not stick to a
    worker whose first request comes in that moment."""
    import torch

    from vgiga_service.repository import LoadedVersion

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    engine = InferenceEngine(workers=1, max_batch=1, max_queue=4)
    try:
        engine.start()  # returns once the worker has taken its count
        torch.set_num_threads(1)
        entry = LoadedVersion("m", 1, _ThreadCountModel(), Path("."), (), 0.0)
        vol = TsdfVolume(np.zeros((40, 40, 40), np.float32))
        got = asyncio.run(engine.run(entry, vol, DetectParams(), None))
        assert got.result == 2
    finally:
        torch.set_num_threads(threads)
        engine.stop()


async def _until(done: Callable[[], bool], what: str, timeout: float = 10.0) -> None:
    """Yield to the event loop until `done()` holds; fail naming `what` after `timeout` s."""
    end = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < end, f"not within {timeout} s: {what}"
        await asyncio.sleep(0.005)


async def _worker_busy(model: _SlowModel) -> None:
    """Wait until the engine's worker is inside `model.detect` (blocked on its gate)."""
    assert await asyncio.to_thread(model.computing.wait, 10), "the worker never started"


def _started_engine(model: object) -> tuple[InferenceEngine, object, TsdfVolume]:
    """A one-worker engine (batches of up to 4) serving `model` as m version 1."""
    from vgiga_service.repository import LoadedVersion

    engine = InferenceEngine(workers=1, max_batch=4, max_queue=8)
    engine.start()
    return (engine, LoadedVersion("m", 1, model, Path("."), (), 0.0),
            TsdfVolume(np.zeros((40, 40, 40), np.float32)))


def test_engine_batches_what_is_queued_and_drops_expired_requests() -> None:
    model = _SlowModel()
    engine, entry, vol = _started_engine(model)

    async def scenario() -> list:
        first = asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=0), None))
        await _worker_busy(model)  # the worker now blocks on request 0
        late = asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=99),
                                                time.monotonic() + 0.05))
        rest = [asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=s), None))
                for s in (1, 2, 3)]
        # the late request's caller gives up while it is queued; the others queue too
        await asyncio.wait({late}, timeout=10)
        assert late.done(), "the 50 ms deadline did not end the queued request"
        await _until(lambda: engine.pending == 5, "1 running + 4 queued requests")
        model.gate.set()
        return await asyncio.gather(first, late, *rest, return_exceptions=True)

    out = asyncio.run(scenario())
    engine.stop()
    assert [o.result for o in (out[0], *out[2:])] == ["r0", "r1", "r2", "r3"]
    assert isinstance(out[1], ServiceError) and out[1].kind is ErrorKind.DEADLINE_EXCEEDED
    assert model.calls == [1, 3]  # the three waiting requests went through in one batch
    assert out[2].batch_size == 3


class _OneBadRequestModel(_SlowModel):
    """Fails any call that includes the request with seed 13, as a model that cannot
    handle one input fails the whole batch it is in."""

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> str:
        if params.seed == 13:
            raise RuntimeError("cannot handle this grid")
        return super().detect(vol, params)

    def detect_batch(self, items: list, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> list[str]:
        self.calls.append(len(items))
        if any(p.seed == 13 for _, p in items):
            raise RuntimeError("cannot handle this grid")
        return [f"r{p.seed}" for _, p in items]


def test_one_failing_request_does_not_fail_the_others_in_its_batch(
        caplog: pytest.LogCaptureFixture) -> None:
    model = _OneBadRequestModel()
    engine, entry, vol = _started_engine(model)

    async def scenario() -> list:
        first = asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=0), None))
        await _worker_busy(model)  # the worker now blocks on request 0
        rest = [asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=s), None,
                                                 request_id=f"req-{s}"))
                for s in (1, 13, 2)]
        await _until(lambda: engine.pending == 4, "1 running + 3 queued requests")
        model.gate.set()
        return await asyncio.gather(first, *rest, return_exceptions=True)

    try:
        out = asyncio.run(scenario())
    finally:
        engine.stop()
    assert [out[i].result for i in (0, 1, 3)] == ["r0", "r1", "r2"]
    assert isinstance(out[2], ServiceError) and out[2].kind is ErrorKind.INTERNAL
    assert "cannot handle this grid" in str(out[2])
    assert model.calls == [1, 3, 1, 1]  # the batch of 3 failed; 1 and 2 then ran alone
    failed = [r for r in caplog.records if r.getMessage().startswith("inference failed")]
    assert [r.getMessage() for r in failed] == [
        f"inference failed for request req-13 ({entry.name} version {entry.version})"]
    assert out[1].batch_size == 1 and out[3].batch_size == 1


def test_reload_keeps_the_old_version_when_the_new_one_fails(tmp_path: Path) -> None:
    write_version(tmp_path, "vgiga", 1, seed=0)
    repo = ModelRepository(tmp_path)
    repo.load_all()
    before = repo.resolve(None, None)
    (tmp_path / "vgiga" / "2").mkdir()
    (tmp_path / "vgiga" / "2" / "config.json").write_text("{}")
    changes = repo.reload("vgiga")
    assert [(c.version, c.status) for c in changes] == [(1, "unchanged"), (2, "rejected")]
    assert "model.safetensors" in changes[1].reason
    assert repo.resolve(None, None) is before
    with pytest.raises(ServiceError) as e:
        repo.resolve("vgiga", 2)
    assert e.value.kind is ErrorKind.NOT_FOUND


def test_a_request_over_the_sample_limit_is_refused_and_its_batch_mates_are_answered(
        tmp_path: Path) -> None:
    """A real (random) vgiga: the limit is band centres x num_samples, checked before any
    network runs; in a batch only the request over it fails, with 422 naming the knob, and
    the others get the grasps they get alone."""
    from serverproc import demo_grid

    from vgiga.checkpoint import load_model_version
    from vgiga.inference import centre_mask
    from vgiga_service.repository import LoadedVersion

    model = load_model_version(write_version(tmp_path, "vgiga", 1, seed=0))
    grid = demo_grid()
    centres = int(centre_mask(grid, model.detector.cfg).sum())
    assert centres > 100
    vol = TsdfVolume(grid)
    engine = InferenceEngine(workers=1, max_batch=4, max_queue=8, batch_delay_ms=300,
                             max_samples=4 * centres)
    engine.start()
    entry = LoadedVersion("vgiga", 1, model, Path("."), (), 0.0)
    params = [DetectParams(num_samples=n, seed=3, max_grasps=8, min_quality=0.0)
              for n in (2, 5, 4)]

    async def scenario() -> list:
        return await asyncio.gather(*(engine.run(entry, vol, p, None) for p in params),
                                    return_exceptions=True)

    try:
        out = asyncio.run(scenario())
    finally:
        engine.stop()
    refused = out[1]
    assert isinstance(refused, ServiceError) and refused.kind is ErrorKind.INVALID_ARGUMENT
    assert refused.field == "num_samples"
    assert refused.message.startswith(f"num_samples: the request needs {5 * centres} grasp "
                                      f"samples ({centres} grasp centres")
    assert f"limit of {4 * centres}" in refused.message
    for i in (0, 2):  # at the limit is allowed; both ran together, as alone
        assert out[i].batch_size == 2
        alone = model.detect(vol, params[i])
        assert [g.position for g in out[i].result.grasps] == [g.position for g in alone.grasps]
        assert len(alone.grasps) > 0
    # A limit below one sample per centre blames the grid itself.
    engine = InferenceEngine(workers=1, max_batch=1, max_queue=2, max_samples=centres - 1)
    engine.start()
    try:
        with pytest.raises(ServiceError) as e:
            asyncio.run(engine.run(entry, vol, DetectParams(num_samples=1), None))
    finally:
        engine.stop()
    assert e.value.field == "tsdf" and e.value.message.startswith("tsdf: the request needs")


def test_settings_refuse_values_the_server_cannot_run_with() -> None:
    with pytest.raises(ValueError, match="--workers / VGIGA_WORKERS must be >= 1, got 0"):
        Settings.from_env({"VGIGA_WORKERS": "0"})
    with pytest.raises(ValueError, match="--max-samples / VGIGA_MAX_SAMPLES must be >= 0"):
        Settings.from_env({}, max_samples=-1)
    with pytest.raises(ValueError, match=r"^VGIGA_GRPC_MAX_CONNECTION_AGE_S must be >= 0"):
        Settings.from_env({"VGIGA_GRPC_MAX_CONNECTION_AGE_S": "-1"})
    assert Settings.from_env({"VGIGA_MAX_SAMPLES": "0"}).max_samples == 0  # 0 = no limit
    with pytest.raises(ValueError, match=r"--http-port / VGIGA_HTTP_PORT must be 0\.\.65535"):
        Settings.from_env({}, http_port=99999)
    with pytest.raises(ValueError, match=r"--grpc-port / VGIGA_GRPC_PORT must be -1\.\.65535"):
        Settings.from_env({"VGIGA_GRPC_PORT": "-2"})


def test_a_request_for_the_default_model_while_none_is_loaded_is_503(tmp_path: Path) -> None:
    """Not ready is Unavailable (retry), not the client's mistake: an empty repository,
    or a default model whose versions did not load."""
    empty = ModelRepository(tmp_path, loader=lambda p: None)
    with pytest.raises(ServiceError) as e:
        empty.resolve(None, None)
    assert e.value.kind is ErrorKind.UNAVAILABLE and e.value.retry_after
    assert "no model is loaded" in e.value.message
    (tmp_path / "a" / "1").mkdir(parents=True)
    (tmp_path / "default").write_text("a\n")
    def bad_checkpoint(path: Path) -> None:
        raise ValueError(f"{path}: bad checkpoint")

    failing = ModelRepository(tmp_path, loader=bad_checkpoint)
    failing.load_all()
    with pytest.raises(ServiceError) as e:
        failing.resolve(None, None)
    assert e.value.kind is ErrorKind.UNAVAILABLE
    assert "the default model 'a' is not loaded" in e.value.message
    with pytest.raises(ServiceError) as e:
        failing.resolve("a", None)  # named: the model is not there
    assert e.value.kind is ErrorKind.NOT_FOUND


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--models", "{tmp}/nowhere"], 2, "is not a directory"),
    (["--http-port", "99999"], 2, "--http-port / VGIGA_HTTP_PORT must be 0..65535"),
    (["--http-port", "{busy}"], 1, "the HTTP server cannot listen on"),
    (["--host", "256.1.1.1"], 1, "the HTTP server cannot listen on 256.1.1.1"),
])
def test_serve_refuses_a_setting_it_cannot_start_with_in_one_line(
        args: list[str], code: int, message: str, tmp_path: Path) -> None:
    import socket
    import subprocess
    import sys

    busy = socket.socket()
    busy.bind(("0.0.0.0", 0))
    busy.listen()
    try:
        argv = [a.format(tmp=tmp_path, busy=busy.getsockname()[1]) for a in args]
        r = subprocess.run([sys.executable, "-m", "vgiga_cli", "serve", "--grpc-port", "-1",
                            "--models", str(tmp_path), *argv],
                           capture_output=True, text=True, timeout=120)
    finally:
        busy.close()
    assert r.returncode == code, r.stderr
    assert message in r.stderr
    assert "Traceback" not in r.stderr


def test_a_request_whose_deadline_passes_mid_inference_stops_there(tmp_path: Path) -> None:
    """The caller has its 504; the worker stops between blocks of samples instead of
    finishing a detect nobody waits for, and serves the next request."""
    from vgiga.checkpoint import load_model_version
    from vgiga.inference import CancelledError
    from vgiga_service.repository import LoadedVersion

    model = load_model_version(write_version(tmp_path, "vgiga", 1, seed=0))
    # every voxel inside the border is a grasp centre (42 768): at 16 samples each, a
    # detect of about a second even on a fast machine
    vol = TsdfVolume(np.ones((40, 40, 40), np.float32))
    big = DetectParams(num_samples=16, seed=1)
    with pytest.raises(CancelledError):
        model.detect(vol, big, cancelled=lambda: True)
    engine = InferenceEngine(workers=1, max_batch=1, max_queue=4)
    engine.start()
    entry = LoadedVersion("vgiga", 1, model, Path("."), (), 0.0)
    try:
        t0 = time.monotonic()
        fut = engine.submit(entry, vol, big, deadline=t0 + 0.3)
        with pytest.raises(ServiceError) as e:
            fut.result(timeout=60)
        stopped_after = time.monotonic() - t0
        assert e.value.kind is ErrorKind.DEADLINE_EXCEEDED
        assert "during its inference, which was stopped there" in e.value.message
        small = engine.submit(entry, TsdfVolume(np.zeros((40, 40, 40), np.float32)),
                              DetectParams(num_samples=1), deadline=None)
        assert small.result(timeout=60).result.grasps == []
    finally:
        engine.stop()
    t0 = time.monotonic()
    model.detect(vol, big)
    whole = time.monotonic() - t0
    assert stopped_after < whole, (stopped_after, whole)
