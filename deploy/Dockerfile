# One image for every marble service: router, plant, axis workers, supervisor, perception, dashboard.
#
#   docker-compose build            (the compose file builds it with network: host)
#   docker build --network host -f deploy/Dockerfile -t marble .
#
# Layers, from the most to the least stable: the base, libGL, the user, the dependencies (rebuilt only when
# requirements.lock changes), the healthcheck, then marble itself (a small wheel, so a code
# change rebuilds in seconds). Works with the classic builder of docker-compose v1 (no BuildKit-only syntax).
ARG BASE_IMAGE=python:3.11-slim

# --- build: the dependency list and marble's wheel -------------------------------------------------------
FROM ${BASE_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3 -m venv /opt/buildenv && /opt/buildenv/bin/pip install --quiet "setuptools>=77" wheel
WORKDIR /src
COPY pyproject.toml README.md ./
COPY LICENSE ./
COPY marble ./marble
RUN /opt/buildenv/bin/pip wheel --quiet --no-deps --no-build-isolation --wheel-dir /wheels .

# --- runtime ----------------------------------------------------------------------------------------------
FROM ${BASE_IMAGE}
# exudyn needs libGL.so.1 even headless; pinocchio (its wheels' OpenMP) libgomp.so.1; procps gives ps/pgrep for
# looking into a running container.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libgomp1 procps \
 && rm -rf /var/lib/apt/lists/*
# A non-root user; its home is the working directory (the dashboard's recordings, rerun's settings).
RUN useradd --create-home --home-dir /home/marble --uid 10001 --user-group --shell /usr/sbin/nologin marble
ENV VIRTUAL_ENV=/opt/marble \
    PATH=/opt/marble/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# Only the runtime dependencies (no test tools), at the locked versions and hashes (scripts/lock writes the file).
COPY requirements.lock /opt/marble-requirements.lock
RUN python3 -m venv /opt/marble \
 && /opt/marble/bin/pip install --quiet --require-hashes --no-deps --requirement /opt/marble-requirements.lock
COPY deploy/healthcheck.sh /opt/marble-deploy/healthcheck.sh
COPY deploy/zenoh /opt/marble-deploy/zenoh
COPY --from=build /wheels /tmp/wheels
RUN /opt/marble/bin/pip install --quiet --no-deps /tmp/wheels/*.whl && rm -rf /tmp/wheels
USER marble
WORKDIR /home/marble
CMD ["marble", "--help"]
