# wavediff, CPU image: the API (`wavediff serve`) and the worker (`wavediff worker`) from one image.
#   docker build -f docker/Dockerfile -t wavediff:cpu .
#   docker run -p 8000:8000 wavediff:cpu          # embedded mode: API + redis-server + one worker
# The UI's browser files (three.js, Swagger UI) from the npm registry; nothing is fetched from a CDN at run time.
FROM node:20-slim AS ui
WORKDIR /src
COPY scripts/build_ui.sh scripts/
COPY server/static/package.json server/static/package-lock.json server/static/
RUN bash scripts/build_ui.sh

FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

# redis-server only for the embedded default; compose runs its own Redis service.
RUN apt-get update \
    && apt-get install -y --no-install-recommends redis-server libgomp1 \
    && rm -rf /var/lib/apt/lists/*

# torch first, from the CPU index, so `.[all]` finds it satisfied instead of pulling a CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /app
COPY pyproject.toml README.md ./
COPY wavediff ./wavediff
COPY models ./models
COPY client ./client
COPY server ./server
COPY worker ./worker
COPY --from=ui /src/server/static/vendor ./server/static/vendor
RUN pip install ".[all]"

RUN useradd --create-home --uid 10001 wavediff
USER wavediff
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=60s --retries=3 \
    CMD python -c "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"
CMD ["wavediff", "serve", "--host", "0.0.0.0", "--port", "8000"]
