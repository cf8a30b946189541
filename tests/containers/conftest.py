"""tests/containers/: the container image and docker/compose.yaml, run with podman, tested from the host
through the SDK. Slow (minutes) and in need of podman and a built image, so a plain ``pytest`` run of the
suite collects none of it: ``make test-containers`` (scripts/containers/test.sh) sets
WAVEDIFF_CONTAINER_TESTS=1, builds the image first and points podman at its configuration in build/podman/."""

from __future__ import annotations

import os

# Collected only on request: without the variable pytest does not even import the test modules.
collect_ignore_glob = [] if os.environ.get("WAVEDIFF_CONTAINER_TESTS") == "1" else ["test_*.py"]
