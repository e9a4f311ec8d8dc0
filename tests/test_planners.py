"""The planner registry finds the shipped planners without the caller importing them first."""
import subprocess
import sys

import pytest

from touchgrasp import planners
from touchgrasp.errors import TouchgraspError


def test_shipped_planners_registered_lazily():
    # a fresh interpreter: nothing but touchgrasp.planners imported
    code = "from touchgrasp import planners; print(','.join(planners.names()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    found = out.stdout.strip().split(",")
    assert "optimise" in found and "network" in found and "network+optimise" in found
    assert planners.make("network+optimise").optimise_steps == 100


def test_unknown_planner_names_the_known_ones():
    with pytest.raises(TouchgraspError, match="unknown planner 'cem'.*optimise"):
        planners.make("cem")


def test_register_twice_is_an_error():
    @planners.register("test-only-planner")
    class P:
        name = "test-only-planner"

    with pytest.raises(ValueError, match="registered twice"):
        planners.register("test-only-planner")(P)
    planners._REGISTRY.pop("test-only-planner")
