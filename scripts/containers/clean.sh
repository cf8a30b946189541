#!/usr/bin/env bash
# `make container-clean`: every container, pod, network, volume and image in podman's storage under
# build/podman/ (what `make container-image` and `make test-containers` left), then the folders they made:
# build/podman, build/base (the debootstrap tarball), build/images, build/compose-venv, build/logs.
# Nothing outside the build folder is touched: podman here reads only build/podman's configuration.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
if command -v podman >/dev/null && [[ -d $PODMAN_DIR/storage ]]; then
    log "podman system reset (storage in ${PODMAN_DIR#"$REPO"/})"
    podman system reset --force >/dev/null 2>&1 || true
fi
rm -rf "$PODMAN_DIR" "$BUILD/base" "$BUILD/images" "$BUILD/compose-venv" "$BUILD/logs"
rmdir "$BUILD" 2>/dev/null || true
log "clean"
