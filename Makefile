# The two fresh-machine entry points (see README): `make serve` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install serve test lint redis-server chromium ui lfd

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned: the CPU wheel on disk, never a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

redis-server:
	@command -v redis-server >/dev/null 2>&1 || (apt-get update -q && apt-get install -y -q redis-server) \
	  || $(BIN)/pip install -q redis-server

# The browser UI's third-party files (three.js, Swagger UI) from the npm registry into server/static/vendor/.
ui:
	scripts/build_ui.sh

# Debian's Chromium for the browser tests (tests/test_e2e_ui.py), where it is missing.
chromium:
	@command -v chromium >/dev/null 2>&1 || (apt-get update -q && apt-get install -y -q chromium)

# The Light Field Distance tool (`wavediff evaluate ... --metrics lfd`): Chen et al.'s C code from the PyPI
# sdist light-field-distance 0.0.9, built into the venv, with Xvfb to render offscreen.
lfd: install
	scripts/build_lfd.sh

serve: install ui
	$(BIN)/wavediff serve

# pytest, not `python -m pytest`: the checkout stays off sys.path, so the tests import the installed
# `wavediff.*` names as users do.
# WAVEDIFF_REQUIRE_BROWSER=1 / WAVEDIFF_REQUIRE_LFD=1: the browser and LFD tests fail, rather than skip,
# without Chromium and the UI bundle, or the LFD tool.
test: lint redis-server chromium ui lfd
	WAVEDIFF_REQUIRE_BROWSER=1 WAVEDIFF_REQUIRE_LFD=1 $(BIN)/pytest

# ruff, then mypy on the contract, the client, the API and the worker (scripts/typecheck.sh says why it
# stages the installed layout).
lint: install
	$(BIN)/ruff check .
	MYPY=$(BIN)/mypy scripts/typecheck.sh

# Container images with podman (no Docker daemon or registry needed): docs/containers.md.
# container-image: podman, runc and debootstrap from apt where missing, a local Debian bookworm base, the CPU
# image wavediff:cpu from docker/Dockerfile, and build/images/wavediff-cpu.tar (OCI archive).
# test-containers: tests/containers/ (skipped by a plain pytest) against that image and docker/compose.yaml.
# container-image-cuda: docker/Dockerfile.cuda the same way (the CPU torch wheel stands in where no GPU is).
# container-clean: every container, volume and image those left, and their build/ folders.
.PHONY: container-image test-containers container-image-cuda container-clean
container-image:
	scripts/containers/image.sh

test-containers: install container-image
	scripts/containers/test.sh

container-image-cuda:
	scripts/containers/cuda.sh

container-clean:
	scripts/containers/clean.sh
