# syntax=docker/dockerfile:1
# wavediff, CPU image: the API (`wavediff serve`) and the worker (`wavediff worker`) from one image.
#   docker build -f docker/Dockerfile -t wavediff:cpu .
#   docker run --read-only --tmpfs /tmp -p 8000:8000 wavediff:cpu   # embedded: API + redis-server + a worker
# Build secrets (mounted only for the RUN steps that name them, kept in no layer), each optional:
#   --secret id=ca,src=/etc/ssl/certs/ca-certificates.crt   a CA bundle for pip and npm (a TLS-intercepting proxy)
#   --secret id=pipconf,src=$HOME/.config/pip/pip.conf      pip's index settings (a private mirror, credentials)
#   --secret id=npmrc,src=$HOME/.npmrc                      npm's
# Build arguments are recorded in the image's history: never put a credential in one.
# Without a registry (scripts/containers/image.sh, `make container-image`): BASE is a local Debian bookworm
# made by debootstrap, and the CPU torch wheel comes from a folder mounted into the build (TORCH_FIND_LINKS).
# docs/containers.md says what was measured, and how.

# Any Debian bookworm with apt; its python3 is used where it has one with venv, else Debian's (3.11).
ARG BASE=python:3.11-slim-bookworm

# ---- the UI's browser files (three.js, Swagger UI) from the npm registry, by scripts/build_ui.sh ----
FROM ${BASE} AS ui
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends nodejs npm \
    && rm -rf /var/lib/apt/lists/*
COPY scripts/build_ui.sh /src/scripts/
COPY server/static/package.json server/static/package-lock.json /src/server/static/
RUN --mount=type=secret,id=ca --mount=type=secret,id=npmrc \
    if [ -s /run/secrets/ca ]; then export NPM_CONFIG_CAFILE=/run/secrets/ca; fi \
    && if [ -s /run/secrets/npmrc ]; then export NPM_CONFIG_USERCONFIG=/run/secrets/npmrc; fi \
    && bash /src/scripts/build_ui.sh \
    && rm -rf /src/server/static/node_modules /root/.npm

# ---- runtime: Python, redis-server (for the embedded default; compose runs its own Redis service) ----
FROM ${BASE}
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
RUN pkgs="redis-server libgomp1"; python3 -c 'import ensurepip, venv' 2>/dev/null || pkgs="$pkgs python3 python3-venv"; \
    apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $pkgs \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/log/apt /var/log/dpkg.log \
    && useradd --uid 10001 --user-group --home-dir /home/wavediff --create-home --shell /usr/sbin/nologin wavediff \
    && install -d -o 10001 -g 10001 /data \
    && python3 -m venv /opt/wavediff
ENV PATH=/opt/wavediff/bin:$PATH
# torch first, the CPU build, so that the requirements find it satisfied instead of pulling a CUDA one. The
# `+cpu` pin matches only the CPU index (or a folder of CPU wheels, TORCH_FIND_LINKS), never PyPI's CUDA wheel;
# the last step checks it. (This step reads the same as docker/Dockerfile.cuda's, which shares its layers.)
# torch/test holds C++ test binaries (80 MB) nothing runs.
ARG TORCH=torch==2.13.0+cpu
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_FIND_LINKS=
RUN --mount=type=secret,id=ca --mount=type=secret,id=pipconf \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi \
    && if [ -s /run/secrets/pipconf ]; then export PIP_CONFIG_FILE=/run/secrets/pipconf; fi \
    && if [ -n "$TORCH_FIND_LINKS" ]; then pip install --find-links "$TORCH_FIND_LINKS" "$TORCH"; \
       else pip install --index-url "$TORCH_INDEX_URL" "$TORCH"; fi \
    && rm -rf /opt/wavediff/lib/python3*/site-packages/torch/test
# The dependencies of `.[all]` (from pyproject.toml alone), then the project: a code change rebuilds only that.
COPY pyproject.toml docker/requirements.py /src/
RUN --mount=type=secret,id=ca --mount=type=secret,id=pipconf \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi \
    && if [ -s /run/secrets/pipconf ]; then export PIP_CONFIG_FILE=/run/secrets/pipconf; fi \
    && python /src/requirements.py /src/pyproject.toml all > /src/requirements.txt \
    && pip install -r /src/requirements.txt
COPY README.md /src/
COPY wavediff /src/wavediff
COPY models /src/models
COPY client /src/client
COPY server /src/server
COPY worker /src/worker
COPY --from=ui /src/server/static/vendor /src/server/static/vendor
RUN --mount=type=secret,id=ca --mount=type=secret,id=pipconf \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi \
    && if [ -s /run/secrets/pipconf ]; then export PIP_CONFIG_FILE=/run/secrets/pipconf; fi \
    && pip install "/src[all]" \
    && pip check \
    && rm -rf /src \
    && python -c "import wavediff.server, pathlib; p = pathlib.Path(wavediff.server.__file__).parent; \
assert (p / 'static/vendor/versions.json').is_file(), 'the UI bundle is missing'" \
    && NUMBA_CACHE_DIR=/opt/wavediff/numba-cache \
       python -c "from wavediff.models.representation import tsdf; tsdf.warm_up()"
COPY docker/entrypoint.sh /usr/local/bin/wavediff-entrypoint
# Everything the processes write goes under /tmp (a tmpfs with --read-only): the embedded Redis's temp
# folder, numba's JIT cache (seeded by the entrypoint from the one compiled above), torch's caches, the
# worker's heartbeat file. Mount a volume at /data and set
# WAVEDIFF_DATA_DIR=/data to keep the embedded Redis's append-only file across restarts.
ENV TMPDIR=/tmp XDG_CACHE_HOME=/tmp/.cache NUMBA_CACHE_DIR=/tmp/.cache/numba \
    WAVEDIFF_HOST=0.0.0.0 WAVEDIFF_PORT=8000
USER 10001:10001
WORKDIR /home/wavediff
EXPOSE 8000
# Healthy = ready to run jobs (/readyz: Redis reachable and a worker has its model loaded). compose.yaml
# overrides it per service (the API's /healthz, the worker's heartbeat file).
HEALTHCHECK --interval=15s --timeout=5s --start-period=120s --retries=3 \
    CMD ["python3", "-c", "import os, urllib.request as u; u.urlopen('http://127.0.0.1:%s/readyz' % os.environ.get('WAVEDIFF_PORT', '8000'), timeout=4)"]
RUN python -c "import torch; assert torch.__version__.endswith('+cpu'), torch.__version__"
ENTRYPOINT ["/usr/local/bin/wavediff-entrypoint"]
CMD ["wavediff", "serve"]
