#!/bin/sh
# The images' entrypoint: seed numba's JIT cache, compiled at build time (the TSDF kernels), into the
# writable NUMBA_CACHE_DIR (a tmpfs under --read-only: numba uses no cache folder it cannot write), so that
# a container's workers start in seconds instead of compiling for two minutes; then run the command.
# A CPU other than the build machine's misses that cache and compiles into the same folder.
seed=/opt/wavediff/numba-cache
if [ -n "${NUMBA_CACHE_DIR:-}" ] && [ -d "$seed" ] && [ ! -e "$NUMBA_CACHE_DIR" ]; then
    mkdir -p "$NUMBA_CACHE_DIR" && cp -R "$seed/." "$NUMBA_CACHE_DIR/" \
        || echo "wavediff-entrypoint: cannot seed $NUMBA_CACHE_DIR; numba compiles on first use" >&2
fi
exec "$@"
