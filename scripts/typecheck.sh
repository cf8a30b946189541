#!/usr/bin/env bash
# mypy cannot follow setuptools' package-dir editable finder: give it the installed layout as symlinks.
set -euo pipefail
cd "$(dirname "$0")/.."
stage=build/typecheck/wavediff
rm -rf build/typecheck && mkdir -p "$stage"
ln -s "$PWD/wavediff/__init__.py" "$stage/__init__.py"
ln -s "$PWD/wavediff/cli" "$stage/cli"
for pkg in client server worker models; do ln -s "$PWD/$pkg" "$stage/$pkg"; done
MYPYPATH=build/typecheck exec "${MYPY:-.venv/bin/mypy}" -p wavediff.client -p wavediff.server -p wavediff.worker "$@"
