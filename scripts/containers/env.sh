# Sourced by the scripts in scripts/containers/: podman with its own configuration and storage in the build
# folder (build/podman/), nothing global. ../shared/research/containers.md says why each setting is there.
# shellcheck shell=bash
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
BUILD=${WAVEDIFF_BUILD_DIR:-$REPO/build}
PODMAN_DIR=$BUILD/podman
export CONTAINERS_CONF=$PODMAN_DIR/containers.conf
export CONTAINERS_STORAGE_CONF=$PODMAN_DIR/storage.conf
# Registries: none is reachable here; short names must not send podman to docker.io.
export CONTAINERS_REGISTRIES_CONF=$PODMAN_DIR/registries.conf
BASE_IMAGE=localhost/debian:bookworm
IMAGE=${WAVEDIFF_IMAGE:-localhost/wavediff:cpu}

log() { printf '[containers %(%H:%M:%S)T] %s\n' -1 "$*" >&2; }

podman_config() {
    mkdir -p "$PODMAN_DIR"/{storage,run,tmp,networks}
    # The host's hard limits (a sandbox without CAP_SYS_RESOURCE): podman's defaults ask for more.
    local nofile nproc
    nofile=$(ulimit -Hn); nproc=$(ulimit -Hu)
    [[ $nofile == unlimited || $nofile -gt 1048576 ]] && nofile=1048576
    [[ $nproc == unlimited || $nproc -gt 32768 ]] && nproc=32768
    cat > "$CONTAINERS_CONF.tmp" <<CONF
# Written by scripts/containers/env.sh; podman reads it through CONTAINERS_CONF.
[containers]
default_ulimits = ["nofile=$nofile:$nofile", "nproc=$nproc:$nproc"]

[engine]
# crun refuses a host that mixes cgroup v1 and v2; runc with cgroupfs does not need systemd.
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
events_logfile_path = "$PODMAN_DIR/tmp/events.log"
tmp_dir = "$PODMAN_DIR/tmp"

[network]
network_config_dir = "$PODMAN_DIR/networks"
CONF
    # Without a storage.conf podman's database records an empty graph driver and every exit hangs 20 s.
    cat > "$CONTAINERS_STORAGE_CONF.tmp" <<CONF
[storage]
driver = "overlay"
graphroot = "$PODMAN_DIR/storage"
runroot = "$PODMAN_DIR/run"
CONF
    cat > "$CONTAINERS_REGISTRIES_CONF.tmp" <<'CONF'
unqualified-search-registries = []
short-name-mode = "disabled"
CONF
    local f
    for f in "$CONTAINERS_CONF" "$CONTAINERS_STORAGE_CONF" "$CONTAINERS_REGISTRIES_CONF"; do
        if cmp -s "$f.tmp" "$f"; then rm "$f.tmp"; else mv "$f.tmp" "$f"; fi
    done
}

podman_config
