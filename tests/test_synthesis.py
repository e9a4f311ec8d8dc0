"""Grasp synthesis: the grasp-set contract, seeds, pre-grasp/squeeze and the CLI (the issue's
success rates are in test_synthesis_targets.py and test_synthesis_stable.py)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from click.testing import CliRunner

from touchgrasp import objects
from touchgrasp.cli import cli
from touchgrasp.dataset import save
from touchgrasp.errors import TouchgraspError
from touchgrasp.grasps import GraspSet
from touchgrasp.hand import HandModel
from touchgrasp.synthesis import SynthesisConfig, SynthesisError, synthesize


@pytest.fixture(scope="module")
def stapler():
    return objects.generate("stapler", seed=0)


@pytest.fixture(scope="module")
def small_run(stapler):
    return synthesize(stapler, "staple", num=8, seed=3, steps=30)


def test_grasp_set_contract(small_run, stapler, tmp_path):
    gs = small_run
    assert isinstance(gs, GraspSet) and len(gs) == 8
    assert gs.q.shape == (8, 22) and gs.R.shape == (8, 3, 3) and gs.T.shape == (8, 3)
    assert gs.method == "optimise/functional" and gs.task == "staple" and gs.object == stapler.name
    assert int(gs.code) == int(stapler.task("staple").area("head").code)
    assert np.allclose(gs.R @ np.transpose(gs.R, (0, 2, 1)), np.eye(3), atol=1e-5)
    model = HandModel.shadow()
    lo, hi = (x.numpy() for x in model.limits(22))
    for q in (gs.q, gs.q_pregrasp, gs.q_squeeze):
        assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
    # coupled joints: J1 follows J2 for the four fingers, as on the real hand
    names = gs.joint_names
    for f in ("FF", "MF", "RF", "LF"):
        assert np.allclose(gs.q[:, names.index(f"{f}J1")], gs.q[:, names.index(f"{f}J2")])
    for k in ("energy", "qm", "penetration_mm", "code_satisfaction", "doc_cm"):
        assert gs.metrics[k].shape == (8,)
    from touchgrasp.shapes import shape_signature

    assert gs.provenance == {"object_shape": shape_signature(stapler.vertices, stapler.faces)}  # checked on execution
    path = gs.save(tmp_path / "g.npz")
    with np.load(path, allow_pickle=False) as z:
        assert "q_pregrasp" in z.files and "metric/qm" in z.files


def test_same_seed_same_grasps_other_seed_differs(stapler, small_run):
    again = synthesize(stapler, "staple", num=8, seed=3, steps=30)
    assert np.array_equal(again.q, small_run.q) and np.array_equal(again.T, small_run.T)
    other = synthesize(stapler, "staple", num=8, seed=4, steps=30)
    assert not np.allclose(other.T, small_run.T)


def test_default_targets_are_the_planners_along_the_closing_direction(small_run, stapler):
    """The set's pre-grasp and squeeze: q opened by 0.2 and closed on by PLANNER_SQUEEZE along the
    simulation protocol's closing direction, inside the joint limits (the network planner's too)."""
    from touchgrasp.sim.closing import PLANNER_SQUEEZE, closing_directions

    gs = small_run
    lo, hi = (x.numpy() for x in HandModel.shadow().limits(22))
    d = closing_directions(gs.joint_names, gs.q)
    np.testing.assert_allclose(gs.q_squeeze, np.clip(gs.q + PLANNER_SQUEEZE * d, lo, hi), atol=1e-6)
    np.testing.assert_allclose(gs.q_pregrasp, np.clip(gs.q - 0.2 * d, lo, hi), atol=1e-6)
    with pytest.raises(SynthesisError, match="targets"):
        synthesize(stapler, "staple", num=2, steps=2, config=SynthesisConfig(targets="firm"))


def test_synthesize_cli_writes_the_contact_targets_when_asked(stapler, tmp_path):
    from touchgrasp.sim.closing import closing_targets

    path = save(stapler, tmp_path / "stapler.usda")
    outs = {}
    for t in ("closing", "contact"):
        outs[t] = tmp_path / f"{t}.npz"
        r = CliRunner().invoke(cli, ["synthesize", str(path), "-n", "2", "--steps", "5", "--targets", t, "-q",
                                     "-o", str(outs[t])])
        assert r.exit_code == 0, r.output
    a, b = GraspSet.load(outs["closing"]), GraspSet.load(outs["contact"])
    np.testing.assert_allclose(a.q_squeeze, closing_targets(a.joint_names, a.q)[1], atol=1e-5)
    assert np.array_equal(a.q, b.q) and not np.allclose(b.q_squeeze, closing_targets(b.joint_names, b.q)[1], atol=1e-3)


def test_contact_targets_open_towards_the_open_hand_and_squeeze_deeper(stapler):
    gs = synthesize(stapler, "staple", num=8, seed=3, steps=30, config=SynthesisConfig(targets="contact"))
    model = HandModel.shadow()
    openq = model.named_pose("open").numpy()
    # pre-grasp lies between the grasp and the open hand
    assert np.all(np.abs(gs.q_pregrasp - openq) <= np.abs(gs.q - openq) + 1e-6)
    mesh = trimesh.Trimesh(stapler.vertices, stapler.faces, process=False)

    def depth_of_contacts(q):
        st = model.forward(torch.tensor(q), torch.tensor(gs.R), torch.tensor(gs.T))
        p = st.contact_points.double().numpy().reshape(-1, 3)
        return trimesh.proximity.signed_distance(mesh, p).reshape(len(q), -1)  # positive inside

    d0, d1 = depth_of_contacts(gs.q), depth_of_contacts(gs.q_squeeze)
    touching = d0 > -0.005
    assert touching.any()
    # the candidates in contact move further in on average (a few mm at most)
    assert (d1[touching] - d0[touching]).mean() > 2e-4
    assert (d1[touching] - d0[touching]).max() < 0.02


def test_bad_requests_raise_touchgrasp_errors(stapler):
    with pytest.raises(SynthesisError):
        synthesize(stapler, "staple", num=2, mode="fancy")
    with pytest.raises(TouchgraspError, match="stapler.*no task 'no_such_task'"):
        synthesize(stapler, "no_such_task", num=2, steps=1)


def test_cli_writes_a_loadable_set_and_refuses_to_overwrite(stapler, tmp_path):
    usd = save(stapler, tmp_path / "stapler.usda")
    out = tmp_path / "grasps.npz"
    args = ["synthesize", str(usd), "--task", "staple", "--num", "4", "--seed", "1", "-o", str(out),
            "--steps", "3", "--quiet"]  # fmt: skip
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    gs = GraspSet.load(out)
    assert len(gs) == 4 and gs.annotation == str(usd) and gs.task == "staple"
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 2 and "exists" in r.output
    assert CliRunner().invoke(cli, args + ["--force"]).exit_code == 0
    r = CliRunner().invoke(cli, ["synthesize", str(usd), "--task", "nope", "-o", str(tmp_path / "x.npz")])
    assert r.exit_code == 2 and "nope" in r.output
    assert CliRunner().invoke(cli, ["synthesize", "--help"]).exit_code == 0


def test_init_grasps_are_refined_not_replaced(stapler):
    """synthesize(init=...) starts from the given poses: with one step it returns them (up to
    the repair's small moves), and from perturbed copies it pulls the parts back onto their
    areas without sampling new starts."""
    good = synthesize(stapler, "staple", num=6, seed=1, steps=120)
    init = (good.q, good.R, good.T)
    out = synthesize(stapler, "staple", seed=0, steps=1, init=init, method="test+init")
    assert len(out) == 6 and out.method == "test+init"
    # each output grasp is one of the inputs, moved by at most a few millimetres
    d = np.linalg.norm(out.T[:, None] - good.T[None], axis=-1).min(axis=1)
    assert np.all(d < 0.005)
    rng = np.random.default_rng(0)
    off = (good.q, good.R, good.T + rng.normal(scale=0.004, size=good.T.shape))
    shaken = synthesize(stapler, "staple", seed=0, steps=1, init=off).metrics["code_satisfaction"].mean()
    back = synthesize(stapler, "staple", seed=0, steps=60, init=off).metrics["code_satisfaction"].mean()
    assert back > shaken
    with pytest.raises(SynthesisError, match="init must be"):
        synthesize(stapler, "staple", init=(good.q[:, :20], good.R, good.T))


def test_object_penetration_term_pushes_a_thin_part_out_of_the_fingers():
    """Scissors' blades are thinner than a finger: without the object-in-hand term the fingers
    swallow them (the hand's samples stay outside the object); with it the same starts end with
    the blades' samples far shallower inside the hand's primitives (object_penetration_mm)."""
    from dataclasses import replace

    from touchgrasp.synthesis import SynthesisConfig

    scissors = objects.generate("scissors", seed=0)
    task = next(iter(scissors.tasks))
    base = SynthesisConfig(steps=40)
    off = synthesize(scissors, task, num=4, seed=0, config=base)
    on = synthesize(scissors, task, num=4, seed=0, config=replace(base, w_object_penetration=10.0))
    deep_off, deep_on = off.metrics["object_penetration_mm"], on.metrics["object_penetration_mm"]
    assert np.mean(deep_off) > 4.0, "the starts do not swallow the blades: the term cannot be tested"
    assert np.mean(deep_on) < 0.3 * np.mean(deep_off)
