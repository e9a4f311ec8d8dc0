"""The issue's functional targets: 64 grasps per object in a short CPU run reach code
satisfaction >= 90% with penetration <= 2 mm (metrics as saved by the optimiser; the metric
code itself is checked against trimesh in tests/test_metrics.py)."""
from __future__ import annotations

import pytest

from touchgrasp import objects
from touchgrasp.synthesis import SynthesisConfig, synthesize


@pytest.mark.slow
@pytest.mark.parametrize("category,task", [("bottle", "hold"), ("stapler", "staple"), ("electric_drill", "use")])
def test_functional_success_rate(category, task):
    ann = objects.generate(category, seed=0)
    gs = synthesize(ann, task, num=64, seed=0, steps=SynthesisConfig().steps)
    ok = (gs.metrics["code_satisfaction"] >= 0.9) & (gs.metrics["penetration_mm"] <= 2.0)
    assert ok.mean() >= 0.8, f"{category}: {ok.mean():.0%} of grasps satisfy >= 90% of the code"
