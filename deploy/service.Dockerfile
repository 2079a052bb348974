# vgiga service image: the server (REST + gRPC), the client and the model core.
#
#   docker build -f deploy/service.Dockerfile -t vgiga-service:0.1.0 .      (from the repo root)
#
# CPU torch by default. For a CUDA build of the same torch version, point pip at a CUDA
# wheel index and run the container with the NVIDIA container toolkit (--gpus all); the
# CUDA wheels bring their own CUDA libraries, so the base image stays the same:
#   --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128
#
# Models are not baked in: mount a model repository (models/<name>/<version>/) at /models.
# A new version is a folder dropped into that volume plus a reload (docs/deployment.md).

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS build
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
# torch first, from the chosen index: `vgiga[core]` pins torch==2.13.0, which a local
# build tag (+cpu, +cu128) satisfies, so the next step keeps this build.
RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"
WORKDIR /src
COPY pyproject.toml README.md ./
# The whole project (one distribution: every package, whatever the extra), so that
# the `vgiga` command finds all its subcommands; the extra picks the dependencies.
COPY vgiga/ vgiga/
COPY cli/ cli/
COPY proto/ proto/
COPY client/ client/
COPY service/ service/
COPY sim_harness/ sim_harness/
RUN pip install ".[service]"

FROM ${PYTHON_IMAGE}
RUN useradd --system --uid 10001 --user-group --no-create-home --home-dir /opt/vgiga vgiga
COPY --from=build /opt/venv /opt/venv
COPY deploy/probe.py deploy/reload.py /opt/vgiga/deploy/
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    VGIGA_MODELS=/models \
    VGIGA_HTTP_PORT=8000 \
    VGIGA_GRPC_PORT=50051
WORKDIR /opt/vgiga
VOLUME ["/models"]
EXPOSE 8000 50051
USER 10001:10001
# Liveness only (the process answers); readiness (/readyz) is for load balancers.
# Shell form so that a port changed through VGIGA_HTTP_PORT is followed.
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
    CMD python /opt/vgiga/deploy/probe.py "http://127.0.0.1:${VGIGA_HTTP_PORT}/healthz"
STOPSIGNAL SIGTERM
CMD ["vgiga", "serve"]
