#!/usr/bin/env bash
# `make container-image`: from nothing on a Debian 12 machine of this project's kind (no registry, no Docker
# daemon, HTTPS through a proxy whose CA only the host's bundle has), build the CPU image wavediff:cpu with
# podman and write it to build/images/wavediff-cpu.tar (an OCI archive).
#   1. podman, runc and debootstrap from apt (skipped when present);
#   2. podman's configuration in build/podman/ (scripts/containers/env.sh; nothing global);
#   3. the base localhost/debian:bookworm: debootstrap --variant=minbase from the host's Debian mirror,
#      with the host's apt source and apt settings (cached: build/base/rootfs.tar, then the image);
#   4. podman build of docker/Dockerfile on that base. The host's CA bundle reaches pip and npm as a build
#      secret (never a layer); the CPU torch wheel comes from /opt/wheels, mounted read-only into the build;
#   5. podman save --format oci-archive (rewritten only when the image changed).
# `image.sh base` stops after step 3; other arguments go to podman build.
# Environment: WAVEDIFF_BUILD_DIR (default build/), CA_BUNDLE, TORCH_WHEELS (a folder of CPU torch wheels;
# empty: TORCH_INDEX_URL), DOCKERFILE, WAVEDIFF_IMAGE, ARCHIVE, WAVEDIFF_SAVE=0 (no archive),
# WAVEDIFF_REBUILD_BASE=1 (debootstrap again).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
CA_BUNDLE=${CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}
TORCH_WHEELS=${TORCH_WHEELS-/opt/wheels}
DOCKERFILE=${DOCKERFILE:-docker/Dockerfile}
ARCHIVE=${ARCHIVE:-$BUILD/images/wavediff-cpu.tar}

ensure_tools() {
    local missing=()
    command -v podman >/dev/null || missing+=(podman)
    command -v runc >/dev/null || missing+=(runc)
    command -v debootstrap >/dev/null || missing+=(debootstrap)
    [[ ${#missing[@]} -eq 0 ]] && return
    log "apt-get install ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q "${missing[@]}" >/dev/null \
        || { apt-get update -q >/dev/null && apt-get install -y -q "${missing[@]}" >/dev/null; }
}

# The first URIs: line of the host's deb822 source (the mirror every apt here uses).
mirror() {
    local uri
    uri=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
    echo "${uri:-http://deb.debian.org/debian}"
}

ensure_base() {
    if [[ ${WAVEDIFF_REBUILD_BASE:-0} != 1 ]] && podman image exists "$BASE_IMAGE"; then
        log "base $BASE_IMAGE: cached"; return
    fi
    local dir=$BUILD/base tar=$BUILD/base/rootfs.tar
    mkdir -p "$dir"
    if [[ ${WAVEDIFF_REBUILD_BASE:-0} == 1 || ! -s $tar ]]; then
        local root=$dir/rootfs
        rm -rf "$root" "$tar.tmp"
        log "debootstrap --variant=minbase bookworm from $(mirror)"
        debootstrap --variant=minbase bookworm "$root" "$(mirror)" > "$dir/debootstrap.log" 2>&1 \
            || { tail -20 "$dir/debootstrap.log" >&2; exit 1; }
        # apt in the image sees the mirror as the host does: its deb822 source (bookworm, -updates, -security)
        # and the apt.conf.d settings that point apt at it (e.g. a snapshot's expired Release files).
        rm -f "$root/etc/apt/sources.list"
        [[ -f /etc/apt/sources.list.d/debian.sources ]] \
            && cp /etc/apt/sources.list.d/debian.sources "$root/etc/apt/sources.list.d/"
        local f
        for f in /etc/apt/apt.conf.d/*; do
            [[ -f $f ]] && grep -q '^[^#/]*Acquire::' "$f" && ! grep -q 'Invoke' "$f" \
                && cp "$f" "$root/etc/apt/apt.conf.d/"
        done
        rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
        tar -C "$root" --numeric-owner -cf "$tar.tmp" . && mv "$tar.tmp" "$tar"
        rm -rf "$root"
    fi
    log "podman import $BASE_IMAGE"
    podman rmi -f "$BASE_IMAGE" >/dev/null 2>&1 || true
    podman import --quiet --change 'CMD ["/bin/bash"]' "$tar" "$BASE_IMAGE" >/dev/null
}

build_image() {
    local secret=() wheels=()
    # The bundle is a secret: mounted at /run/secrets/ca for the RUN steps that name it, in no layer.
    [[ -s $CA_BUNDLE ]] && secret=(--secret "id=ca,src=$CA_BUNDLE")
    # The CPU torch wheel on disk (download.pytorch.org is not reachable here): a read-only volume of the
    # build, in no layer either.
    if [[ -n $TORCH_WHEELS ]] && compgen -G "$TORCH_WHEELS/torch-*+cpu-*.whl" >/dev/null; then
        wheels=(-v "$TORCH_WHEELS:/wheels:ro" --build-arg TORCH_FIND_LINKS=/wheels)
    fi
    local logfile=$BUILD/logs/$(basename "$DOCKERFILE").log
    mkdir -p "$BUILD/logs"
    log "podman build -f $DOCKERFILE -t $IMAGE (base $BASE_IMAGE; output in ${logfile#"$REPO"/})"
    # --format docker: OCI image configs have no HEALTHCHECK; buildah drops it from OCI-format images.
    # Only the step lines on the terminal; the whole output, and its tail on failure, in the log.
    local rc=0 file=$DOCKERFILE
    [[ $file == /* ]] || file=$REPO/$file
    podman build --format docker -f "$file" -t "$IMAGE" --build-arg BASE="$BASE_IMAGE" \
        "${secret[@]}" "${wheels[@]}" "$@" "$REPO" 2>&1 | tee "$logfile" \
        | { grep --line-buffered -E '^(\[[0-9]+/[0-9]+\] )?STEP|Using cache' || true; } \
        | while IFS= read -r line; do printf '%s\n' "${line:0:160}" >&2; done || rc=$?
    if [[ $rc -ne 0 ]]; then
        tail -40 "$logfile" >&2; log "podman build failed ($rc): ${logfile#"$REPO"/}"; exit "$rc"
    fi
}

save_image() {
    local id stamp=$ARCHIVE.id
    id=$(podman image inspect --format '{{.Id}}' "$IMAGE")
    if [[ -s $ARCHIVE && -f $stamp && $(cat "$stamp") == "$id" ]]; then
        log "$ARCHIVE: up to date"; return
    fi
    mkdir -p "$(dirname "$ARCHIVE")"
    rm -f "$ARCHIVE" "$ARCHIVE.tmp"
    log "podman save --format oci-archive -> $ARCHIVE"
    podman save --quiet --format oci-archive -o "$ARCHIVE.tmp" "$IMAGE"
    mv "$ARCHIVE.tmp" "$ARCHIVE" && echo "$id" > "$stamp"
}

main() {
    local t0=$SECONDS
    ensure_tools
    ensure_base
    [[ ${1:-} == base ]] && return
    build_image "$@"
    [[ ${WAVEDIFF_SAVE:-1} == 1 ]] && save_image
    [[ ${WAVEDIFF_SAVE:-1} == 1 ]] || { log "$IMAGE: $((SECONDS - t0)) s"; return; }
    log "$IMAGE: $(podman image inspect --format '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1/1e6}'), \
$ARCHIVE: $(du -m "$ARCHIVE" | cut -f1) MB, $((SECONDS - t0)) s"
}

main "$@"
