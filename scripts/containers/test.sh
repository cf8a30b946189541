#!/usr/bin/env bash
# `make test-containers`: tests/containers/ against the image that `make container-image` built, through the
# SDK from the host: the image on its own (embedded `wavediff serve`, non-root, read-only root filesystem,
# HEALTHCHECK, no CA bundle or index settings left in it) and docker/compose.yaml brought up with
# podman-compose from PyPI (Redis, the API, 2 workers; kill -9, Redis restart, scaling, down).
# podman-compose lives in its own venv, build/compose-venv (pinned below); the SDK and pytest in .venv.
# Arguments go to pytest (e.g. -k compose, -x).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
PODMAN_COMPOSE_VERSION=${PODMAN_COMPOSE_VERSION:-1.6.0}
VENV=$BUILD/compose-venv

if [[ ! -x $VENV/bin/podman-compose || ! -f $VENV/.podman-compose-$PODMAN_COMPOSE_VERSION ]]; then
    log "podman-compose $PODMAN_COMPOSE_VERSION (PyPI) into ${VENV#"$REPO"/}"
    rm -rf "$VENV"
    "${PY:-python3}" -m venv "$VENV"
    "$VENV/bin/pip" install -q "podman-compose==$PODMAN_COMPOSE_VERSION"
    touch "$VENV/.podman-compose-$PODMAN_COMPOSE_VERSION"
fi
podman image exists "$IMAGE" || { log "no image $IMAGE: run make container-image first"; exit 1; }

export WAVEDIFF_CONTAINER_TESTS=1 PODMAN_COMPOSE=$VENV/bin/podman-compose WAVEDIFF_IMAGE=$IMAGE
cd "$REPO"
t0=$SECONDS
rc=0
"$REPO/.venv/bin/pytest" tests/containers -p no:cacheprovider "$@" || rc=$?
log "tests/containers: $((SECONDS - t0)) s (exit $rc)"
exit "$rc"
