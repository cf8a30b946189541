"""Shared test fixtures: the read-only ../shared data folder (tests skip cleanly without it)."""

from __future__ import annotations

from pathlib import Path

import pytest

# Test modules import helpers from this plugin (`from service_fixtures import ...`); let pytest rewrite its asserts.
pytest.register_assert_rewrite("service_fixtures")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not (SHARED / "meshes").is_dir():
        pytest.skip("../shared/meshes is not present")
    return SHARED


@pytest.fixture(scope="session")
def furniture_dir(shared_dir: Path) -> Path:
    return shared_dir / "meshes" / "furniture"


@pytest.fixture(scope="session")
def awkward_dir(shared_dir: Path) -> Path:
    return shared_dir / "meshes" / "awkward"
