"""Shared test fixtures: paths to optional shared data, small sizes."""

import os
import pathlib

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REFERENCE_DATA = SHARED / "reference_data" / "data2020"


@pytest.fixture
def reference_data_dir() -> pathlib.Path:
    """The published dataset; tests that use it skip when it is absent."""
    if not REFERENCE_DATA.is_dir():
        pytest.skip(f"published dataset not found at {REFERENCE_DATA}")
    return REFERENCE_DATA
