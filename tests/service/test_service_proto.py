"""The committed gRPC stubs match the .proto files they were generated from."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2

from vgiga_proto import oip_pb2, oip_pb2_grpc, vgiga_pb2, vgiga_pb2_grpc

ROOT = Path(__file__).resolve().parents[2]
PROTO = ROOT / "proto"
grpc_tools = pytest.importorskip("grpc_tools")


def _protoc(*args: str) -> None:
    r = subprocess.run([sys.executable, "-m", "grpc_tools.protoc", "-I", str(PROTO), *args],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def _strip_json_names(messages: object) -> None:
    """protoc's descriptor sets add json_name, which generated code leaves out."""
    for m in messages:
        for f in m.field:
            f.ClearField("json_name")
        _strip_json_names(m.nested_type)


@pytest.mark.parametrize(("name", "module"), [("vgiga", vgiga_pb2), ("oip", oip_pb2)])
def test_committed_descriptor_matches_the_proto(name: str, module: object,
                                                tmp_path: Path) -> None:
    out = tmp_path / "set.pb"
    _protoc(f"--descriptor_set_out={out}", f"vgiga_proto/{name}.proto")
    fresh = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]
    _strip_json_names(fresh.message_type)
    committed = descriptor_pb2.FileDescriptorProto.FromString(module.DESCRIPTOR.serialized_pb)
    assert committed == fresh, f"regenerate the stubs: scripts/gen_proto.sh ({name}.proto)"


def test_committed_stub_files_match_a_fresh_generation(tmp_path: Path) -> None:
    _protoc(f"--python_out={tmp_path}", f"--grpc_python_out={tmp_path}",
            f"--pyi_out={tmp_path}", "vgiga_proto/vgiga.proto", "vgiga_proto/oip.proto")
    committed_version = re.search(r"GRPC_GENERATED_VERSION = '([^']+)'",
                                  (PROTO / "vgiga_proto" / "vgiga_pb2_grpc.py").read_text())
    fresh_version = re.search(r"GRPC_GENERATED_VERSION = '([^']+)'",
                              (tmp_path / "vgiga_proto" / "vgiga_pb2_grpc.py").read_text())
    if committed_version.group(1) != fresh_version.group(1):
        pytest.skip("installed grpcio-tools differs from the one that wrote the stubs; the "
                    "descriptor test above still compares the contract")
    for f in sorted((tmp_path / "vgiga_proto").iterdir()):
        assert f.read_text() == (PROTO / "vgiga_proto" / f.name).read_text(), f.name


def test_services_have_the_documented_methods() -> None:
    g = vgiga_pb2.DESCRIPTOR.services_by_name["GraspDetection"]
    assert g.full_name == "vgiga.v1.GraspDetection"
    assert [m.name for m in g.methods] == ["Detect", "ListModels", "GetModel", "ReloadModel"]
    o = oip_pb2.DESCRIPTOR.services_by_name["GRPCInferenceService"]
    assert o.full_name == "inference.GRPCInferenceService"
    assert {m.name for m in o.methods} == {"ServerLive", "ServerReady", "ModelReady",
                                           "ServerMetadata", "ModelMetadata", "ModelInfer"}
    assert hasattr(vgiga_pb2_grpc, "GraspDetectionStub")
    assert hasattr(oip_pb2_grpc, "GRPCInferenceServiceStub")
