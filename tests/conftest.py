"""Shared fixtures: paths to ../shared/assets (skip with a reason when absent)."""
from __future__ import annotations

import os

import pytest

from touchgrasp.paths import shared_assets_root

# Tests run on CPU; keep thread pools small so two pytest workers share two cores fairly.
os.environ.setdefault("OMP_NUM_THREADS", "1")
try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass


@pytest.fixture(scope="session")
def shared_assets():
    root = shared_assets_root()
    if root is None:
        pytest.skip("../shared/assets is absent (reference assets are not part of the project)")
    return root


@pytest.fixture(scope="session")
def ycb_root(shared_assets):
    root = shared_assets / "ycb"
    if not root.is_dir():
        pytest.skip("../shared/assets/ycb is absent")
    return root


@pytest.fixture(scope="session")
def shadow_urdf_reference(shared_assets):
    path = shared_assets / "shadow_hand_urdf" / "shadow_hand_right.urdf"
    if not path.is_file():
        pytest.skip("../shared/assets/shadow_hand_urdf is absent")
    return path
