"""Shared fixtures: paths to ../shared/assets (skip with a reason when absent), small datasets."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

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


@pytest.fixture()
def two_objects(tmp_path):
    """(folder, names): two bundled objects with a split.json that puts both in train."""
    bundled = Path(__file__).resolve().parents[1] / "annotations" / "objects"
    src = tmp_path / "objects"
    src.mkdir()
    names = sorted(["bottle_003", "banana_001"])
    for n in names:
        shutil.copy(bundled / f"{n}.usdc", src / f"{n}.usdc")
    (src / "split.json").write_text(json.dumps({"version": 1, "seed": 0, "test_fraction": 0.0,
                                                "train": names, "test": []}))
    return src, names
