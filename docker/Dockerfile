# syntax=docker/dockerfile:1
# vosc-mission for the companion board (arm64, e.g. Raspberry Pi 4/5) and amd64.
#
#   docker buildx build --platform linux/arm64,linux/amd64 -f docker/Dockerfile -t vosc-mission .
#   docker compose -f docker/compose.yaml up
#
# Both stages run docker/install.sh, the same script tests/test_packaging.py runs:
# build the wheel, then install it without extras into a fresh venv (/opt/vosc/venv) and
# compile the planner kernel (`vosc compile`) into NUMBA_CACHE_DIR, which the vosc user
# owns (numba only uses a cache directory it can write; a CPU other than the build's
# recompiles once, into the same place).

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# ---- build: the pure wheel (no compiled kernels: VOSC_BUILD_KERNELS=0 in install.sh), built
#      once on the build machine's arch; the runtime stage compiles on the target ----
FROM --platform=$BUILDPLATFORM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY vosc_mission ./vosc_mission
COPY docker/install.sh /usr/local/bin/vosc-install
RUN vosc-install wheel /src /dist

# ---- runtime: target arch; dependencies come as binary wheels (no compiler needed) ----
FROM ${PYTHON_IMAGE} AS runtime
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 \
    MPLCONFIGDIR=/tmp/matplotlib MPLBACKEND=Agg \
    NUMBA_CACHE_DIR=/var/cache/vosc-numba
COPY --from=build /dist /dist
COPY docker/install.sh /usr/local/bin/vosc-install
RUN vosc-install venv /dist /opt/vosc/venv && rm -rf /dist

# Non-root; dialout (gid 20 in Debian and Raspberry Pi OS) may open /dev/ttyAMA0.
RUN groupadd --system --gid 10001 vosc \
    && useradd --system --uid 10001 --gid vosc --groups dialout \
       --home-dir /var/lib/vosc --create-home --shell /usr/sbin/nologin vosc \
    && mkdir -p /missions /var/log/vosc \
    && chown vosc:vosc /var/log/vosc \
    && chown -R vosc:vosc /var/cache/vosc-numba
COPY --chown=root:root missions /opt/vosc/missions

ENV PATH=/opt/vosc/venv/bin:$PATH
USER vosc
# fly-mission writes each flight to ./flight-logs/fly-<UTC> unless --log says otherwise.
WORKDIR /var/log/vosc
VOLUME ["/var/log/vosc"]

ENTRYPOINT ["vosc"]
CMD ["fly-mission", "/missions/mission.yaml", "--connect", "serial:///dev/ttyAMA0:921600"]
