# The two fresh-machine entry points (see README): `make serve` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install serve test lint redis-server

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

serve: install
	$(BIN)/wavediff serve

# pytest, not `python -m pytest`: the checkout stays off sys.path, so the tests import the installed
# `wavediff.*` names as users do.
test: lint redis-server
	$(BIN)/pytest

# ruff, then mypy on the contract, the client, the API and the worker (scripts/typecheck.sh says why it
# stages the installed layout).
lint: install
	$(BIN)/ruff check .
	MYPY=$(BIN)/mypy scripts/typecheck.sh
