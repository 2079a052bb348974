#!/usr/bin/env bash
# Regenerate the committed gRPC stubs in proto/vgiga_proto/ from its .proto files.
# Needs grpcio-tools (the [dev] extra). tests/service/test_service_proto.py checks that
# the committed stubs match what this script writes.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
"$PY" -m grpc_tools.protoc -I proto --python_out=proto --grpc_python_out=proto \
  --pyi_out=proto proto/vgiga_proto/*.proto
