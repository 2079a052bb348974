"""Just after start-up a server is ready on its default model while it still loads the
others, one after another. A model still on its way in is listed under `loading` (REST
and gRPC alike), a request for it is told to retry (503 / UNAVAILABLE), OIP calls it not
ready, and a benchmark that asks for it waits for it instead of failing with "no such
model". Rejected versions and skipped folders are listed over gRPC as over REST."""

from __future__ import annotations

import time
from pathlib import Path

import grpc
import httpx
import pytest
from serverproc import FAST, demo_grid, start_server, write_version
from test_service_repository import hostile_copy

from vgiga_client import Client, errors
from vgiga_proto import oip_pb2, oip_pb2_grpc, vgiga_pb2, vgiga_pb2_grpc


def _listing(c: httpx.Client) -> dict:
    r = c.get("/models")
    assert r.status_code == 200, r.text
    return r.json()


def test_models_still_loading_are_listed_and_waited_for(tmp_path: Path) -> None:
    from vgiga_sim.evaluate.server import resolve_models
    from vgiga_sim.evaluate.settings import RunSettings

    repo = tmp_path / "models"
    write_version(repo, "vgiga", 1, seed=0)
    for version in range(1, 5):  # several versions, each verified in its own process
        write_version(repo, "giga", version, seed=version, model="giga")
    (repo / "giga" / "draft").mkdir()  # not a version number: skipped, and listed so
    hostile_copy(repo / "giga" / "1", repo / "giga" / "9", "hidden")  # out of range
    (repo / "default").write_text("vgiga\n")

    s = start_server(repo, tmp_path / "server.log", wait_for="listening")
    try:
        c = httpx.Client(base_url=s.url, timeout=60)
        channel = grpc.insecure_channel(f"127.0.0.1:{s.grpc_port}")
        stub = vgiga_pb2_grpc.GraspDetectionStub(channel)
        oip = oip_pb2_grpc.GRPCInferenceServiceStub(channel)
        polls: list[dict] = []
        giga_was_loading = False
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            d = _listing(c)
            polls.append(d)
            served = {m["name"] for m in d["models"]}
            if "vgiga" in served and "giga" in d["loading"] and not giga_was_loading:
                giga_was_loading = True
                # the default serves; giga is known and on its way: retry, not "no such model"
                with Client(s.url) as sdk, pytest.raises(errors.Unavailable) as e:
                    sdk.detect(demo_grid(), model="giga", **FAST)
                assert "still loading" in str(e.value) and e.value.retry_after
                ready = c.get("/v2/models/giga/ready")
                assert (ready.status_code, ready.json()["ready"]) == (503, False)
                g = stub.ListModels(vgiga_pb2.ListModelsRequest(), timeout=30)
                assert "giga" in g.loading or "giga" in [m.name for m in g.models]
                if "giga" in g.loading:  # still: OIP over gRPC says not ready, not NOT_FOUND
                    r = oip.ModelReady(oip_pb2.ModelReadyRequest(name="giga"), timeout=30)
                    assert not r.ready
                # a benchmark asking for giga now waits until it is in
                refs = resolve_models(RunSettings(server=s.url, out=str(tmp_path / "out"),
                                                  models=["giga"], retry_budget_s=200))
                assert (refs[0].name, refs[0].serving) == ("giga", 4)
            if not d["loading"] and {"vgiga", "giga"} <= served:
                break
            time.sleep(0.05)
        # never was a model on disk missing from both lists
        for d in polls:
            assert {"vgiga", "giga"} <= {m["name"] for m in d["models"]} | set(d["loading"]), d
        assert giga_was_loading, "no poll saw giga loading after the default was ready"
        final = _listing(c)
        assert final["loading"] == []
        assert [v["version"] for v in next(m for m in final["models"]
                                           if m["name"] == "giga")["versions"]] == [1, 2, 3, 4]
        assert [(r["name"], r["version"]) for r in final["rejected"]] == [("giga", 9)]
        # gRPC lists what REST lists
        g = stub.ListModels(vgiga_pb2.ListModelsRequest(), timeout=30)
        assert list(g.loading) == []
        assert [(r.name, r.version) for r in g.rejected] == [("giga", 9)]
        assert "hidden" in g.rejected[0].reason
        assert [(f.name, f.folder) for f in g.skipped_folders] == [("giga", "draft")]
        for transport in ("rest", "grpc"):
            with Client(s.url if transport == "rest" else f"127.0.0.1:{s.grpc_port}",
                        transport=transport) as sdk:
                ml = sdk.models()
            assert ml.loading == []
            assert [(r.name, r.version) for r in ml.rejected] == [("giga", 9)]
            assert ml.skipped_folders == [("giga", "draft")]
        channel.close()
    finally:
        s.stop()
