"""Shared fixtures: paths of the repository and of the shared reference data."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REFERENCE_PRIORS = SHARED / "reference" / "spd_mean_shapes.npy"


@pytest.fixture(scope="session")
def reference_priors_path() -> Path:
    if not REFERENCE_PRIORS.is_file():
        pytest.skip(f"reference priors not found at {REFERENCE_PRIORS}")
    return REFERENCE_PRIORS
