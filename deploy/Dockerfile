# One image per role, from this one file: the build argument MARBLE_ROLE says which.
#
#   core       marble-core       the axis workers, the router, perception, the supervisor: zenoh, msgspec, numpy and
#                                pinocchio (every arm but the paper's); no Exudyn, Rerun, pyarrow, matplotlib or libGL
#   plant      marble-plant      the core and Exudyn, with libgl1 (Exudyn loads libGL.so.1 even headless)
#   dashboard  marble-dashboard  the core and the Rerun SDK (with pyarrow and pillow)
#   ros2       marble-ros2       the core and rosbags (ROS 2 message types and CDR)
#
#   docker-compose build            (the compose file builds each service's role with network: host)
#   docker build --network host -f deploy/Dockerfile --build-arg MARBLE_ROLE=plant -t marble-plant .
#
# What each role installs is deploy/requirements/<role>.lock (scripts/lock: that role's names at the versions and
# hashes of requirements.lock); what each service imports, tests/test_image_roles.py.
#
# Layers, from the most to the least stable: the base, the user, the core's dependencies (the same layers in every
# role: stored once), the healthcheck; then, per role, its own packages (rebuilt only when its lock changes) and
# marble itself (a small package, so a code change rebuilds in seconds). One stage, on purpose: docker-compose v1's
# classic builder (no BuildKit-only syntax here) builds every stage up to the target, the ones the target does not
# use too, and leaves each stage it built but did not tag (a wheel stage, another role's) as a dangling image.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}
# pinocchio (its wheels' OpenMP) needs libgomp.so.1; procps gives ps/pgrep for looking into a running container.
# apt-get clean: the package cache and apt's own caches (~80 MB) where the base image does not drop them itself.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgomp1 procps \
 && apt-get clean && rm -rf /var/lib/apt/lists/*
# A non-root user; its home is the working directory (the dashboard's recordings, rerun's settings).
RUN useradd --create-home --home-dir /home/marble --uid 10001 --user-group --shell /usr/sbin/nologin marble
ENV VIRTUAL_ENV=/opt/marble \
    PATH=/opt/marble/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# Every role's common part, at the locked versions and hashes: what builds marble (setuptools) and the core.
COPY deploy/requirements/build.lock deploy/requirements/core.lock /opt/marble-requirements/
RUN python3 -m venv /opt/marble \
 && pip install --quiet --require-hashes --no-deps --requirement /opt/marble-requirements/build.lock \
 && pip install --quiet --require-hashes --no-deps --requirement /opt/marble-requirements/core.lock
COPY deploy/healthcheck.sh /opt/marble-deploy/healthcheck.sh
COPY deploy/zenoh /opt/marble-deploy/zenoh

# --- the role's own layers ---------------------------------------------------------------------------------------
ARG MARBLE_ROLE=core
COPY deploy/requirements/plant.lock deploy/requirements/dashboard.lock deploy/requirements/ros2.lock \
     /opt/marble-requirements/
# Its lock holds the core's pins too: those are installed already, pip adds only the role's own.
RUN case "$MARBLE_ROLE" in \
      core|plant|dashboard|ros2) ;; \
      *) echo "MARBLE_ROLE=$MARBLE_ROLE: one of core, plant, dashboard, ros2" >&2; exit 1 ;; \
    esac \
 && if [ "$MARBLE_ROLE" = plant ]; then \
      apt-get update && apt-get install -y --no-install-recommends libgl1 \
      && apt-get clean && rm -rf /var/lib/apt/lists/*; \
    fi \
 && pip install --quiet --require-hashes --no-deps --requirement "/opt/marble-requirements/$MARBLE_ROLE.lock" \
 && echo "$MARBLE_ROLE" > /opt/marble-deploy/role
COPY pyproject.toml README.md LICENSE /tmp/marble-src/
COPY marble /tmp/marble-src/marble
RUN pip install --quiet --no-deps --no-build-isolation /tmp/marble-src && rm -rf /tmp/marble-src
LABEL org.marble.role=$MARBLE_ROLE
USER marble
WORKDIR /home/marble
CMD ["marble", "--help"]
