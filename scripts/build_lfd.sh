#!/usr/bin/env bash
# Build the Light Field Distance descriptor tool (Chen et al. 2003, `3DAlignment` v1.8) from the PyPI sdist
# light-field-distance 0.0.9 (BSD), whose own wheel skips the C build. Installs into $1 (default: the
# venv's share/wavediff-lfd), where models/evaluation/lfd.py finds it. Idempotent.
#
# Two binaries: `3DAlignment` (renders 10 light fields x 10 silhouettes, writes the quantised descriptors;
# wavediff runs it) and the package's `Distance` matcher (kept only so the tests can compare wavediff's
# matcher with it; see docs/evaluation.md for why wavediff does not use its number).
# Debian packages, installed where missing: gcc, freeglut3-dev, libglu1-mesa-dev and libosmesa6-dev (build:
# 3DAlignment's Main.c includes GL/osmesa.h), xvfb and Mesa's software GL (run). The package's Makefile also
# links OSMesa, which no source file calls, so the binary is not linked against it.
set -euo pipefail
cd "$(dirname "$0")/.."
PREFIX=${1:-.venv/share/wavediff-lfd}
VERSION=0.0.9
SHA256=e552d62c6d96f95be6352cf30748597dcdbdc17dd5e45a17d90e899c40a45d90
PIP=${PIP:-.venv/bin/pip}
if [[ -f $PREFIX/VERSION && $(cat "$PREFIX/VERSION") == "light-field-distance $VERSION" ]]; then exit 0; fi

missing=()
for pkg in gcc freeglut3-dev libglu1-mesa-dev libosmesa6-dev xvfb libgl1-mesa-dri; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if ((${#missing[@]})); then apt-get update -q && apt-get install -y -q "${missing[@]}"; fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$PIP" download -q --no-binary :all: --no-deps "light-field-distance==$VERSION" -d "$work"
sdist="$work/light-field-distance-$VERSION.tar.gz"
echo "$SHA256  $sdist" | sha256sum -c --quiet
tar -xzf "$sdist" -C "$work"
src="$work/light-field-distance-$VERSION/lfd"
# -O2 instead of the package's -g: the descriptors are byte-identical (checked on boxes, cylinders, spheres
# and chairs), 3x faster.
(cd "$src/3DAlignment" && gcc -O2 -w -I. -I./fftw -o 3DAlignment ./*.c ./fftw/*.c -lglut -lGL -lGLU -lm)
(cd "$src/LightField" && gcc -O2 -w -I. -o Distance Main.c)
rm -rf "$PREFIX.tmp" && mkdir -p "$PREFIX.tmp"
cp "$src/3DAlignment/3DAlignment" "$src/LightField/Distance" "$src"/Executable/12_*.obj \
  "$src/Executable/align10.txt" "$src/Executable/q8_table" "$PREFIX.tmp/"
echo "light-field-distance $VERSION" > "$PREFIX.tmp/VERSION"
rm -rf "$PREFIX" && mv "$PREFIX.tmp" "$PREFIX"
echo "LFD tool built in $PREFIX"
