"""Shared test fixtures: the real KITTI data in ../shared (skipped with a clear message when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_KITTI = REPO.parent / "shared" / "kitti"


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    if not (SHARED_KITTI / "label_02").is_dir():
        pytest.skip(f"KITTI data not found at {SHARED_KITTI} (the shared data folder ../shared is absent)")
    return SHARED_KITTI
