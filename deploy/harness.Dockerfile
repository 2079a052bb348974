# vgiga harness image: the simulation harness (data generation, clutter-removal
# benchmark) and the client. It talks to a server over the API only: no torch here.
#
#   docker build -f deploy/harness.Dockerfile -t vgiga-harness:0.1.0 .      (from the repo root)

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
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
RUN pip install ".[sim]"

FROM ${PYTHON_IMAGE}
# Open3D's wheel links these (the same list as ./run installs).
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
       libgl1 libegl1 libgomp1 libusb-1.0-0 \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --system --uid 10001 --user-group --no-create-home --home-dir /opt/vgiga vgiga
COPY --from=build /opt/venv /opt/venv
COPY deploy/probe.py /opt/vgiga/deploy/
# HOME and MPLCONFIGDIR in /tmp: compose runs this image as the host user's uid (so that
# reports in a bind mount belong to them), which has no home directory in the image.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    HOME=/tmp \
    MPLCONFIGDIR=/tmp/matplotlib
WORKDIR /opt/vgiga
USER 10001:10001
STOPSIGNAL SIGTERM
CMD ["vgiga", "--help"]
