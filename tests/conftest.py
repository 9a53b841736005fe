"""Shared fixtures: paths of the repository and of the reference data it ships."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import REPO

REFERENCE_PRIORS = REPO / "assets" / "spd_mean_shapes.npy"  # SPD's published means (assets/README.md)


@pytest.fixture(scope="session")
def reference_priors_path() -> Path:
    assert REFERENCE_PRIORS.is_file(), f"the repository's copy of SPD's means is missing: {REFERENCE_PRIORS}"
    return REFERENCE_PRIORS
