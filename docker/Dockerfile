# rockwalk: one image for every service (the entry point is `rockwalk`).
# Build from the repository root:  docker build -f docker/Dockerfile -t rockwalk:0.1.0 .
# Stage 1 builds wheels for the pinned dependencies and the project; stage 2 installs them into a
# slim runtime as a non-root user. Only Debian and PyPI are needed.

ARG PYTHON_IMAGE=python:3.11.7-slim-bookworm

FROM ${PYTHON_IMAGE} AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential git \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY requirements.lock pyproject.toml README.md ./
RUN pip wheel --no-cache-dir --wheel-dir /wheels -r requirements.lock
COPY dynamics ./dynamics
COPY estimator ./estimator
COPY planner ./planner
COPY firmware_bridge ./firmware_bridge
COPY sim ./sim
COPY services ./services
COPY analysis ./analysis
COPY cli ./cli
RUN pip wheel --no-cache-dir --no-deps --wheel-dir /wheels .

FROM ${PYTHON_IMAGE} AS runtime
RUN apt-get update \
 && apt-get install -y --no-install-recommends can-utils libgomp1 tini \
 && rm -rf /var/lib/apt/lists/* \
 && groupadd --system rockwalk && useradd --system --gid rockwalk --create-home rockwalk \
 && usermod -aG dialout rockwalk
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir --no-index --find-links /wheels rockwalk \
 && rm -rf /wheels
COPY docker/config /etc/rockwalk
RUN mkdir -p /var/lib/rockwalk/runs /home/rockwalk/.cache \
 && chown -R rockwalk:rockwalk /var/lib/rockwalk /home/rockwalk
USER rockwalk
WORKDIR /var/lib/rockwalk
ENV RW_RUN_DIR=/var/lib/rockwalk/runs \
    RW_CONFIG_DIR=/etc/rockwalk \
    NUMBA_CACHE_DIR=/home/rockwalk/.cache/numba \
    PYTHONUNBUFFERED=1
# Compile every kernel the services use (each service's warm-up, for every deployment file in
# the image) into NUMBA_CACHE_DIR once at build time, so a service starts in seconds; it prints
# how long that took.
RUN rockwalk warmup --quiet
ENTRYPOINT ["tini", "--", "rockwalk"]
CMD ["--help"]
