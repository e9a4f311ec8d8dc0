"""The shipped URDF files: generated from the table, loadable by SAPIEN (physics only),
pytorch_kinematics and yourdfpy, and read back by HandModel.from_urdf."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from touchgrasp.errors import TouchgraspError
from touchgrasp.hand import FINGER_JOINT_NAMES, JOINT_NAMES, HandModel, shadow_urdf_path
from touchgrasp.hand.urdf import urdf_text, write_urdf


@pytest.mark.parametrize("wrist", [False, True])
def test_shipped_files_are_generated_from_the_table(wrist):
    path = shadow_urdf_path(wrist=wrist)
    assert path.is_file()
    assert path.read_text(encoding="utf-8") == urdf_text(wrist=wrist), "run: touchgrasp hand write-urdf --shipped --force"


@pytest.mark.parametrize("wrist,n", [(False, 22), (True, 24)])
def test_sapien_loads_physics_only_and_pd_reaches_target(wrist, n):
    sapien = pytest.importorskip("sapien")
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(1 / 500)
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    robot = loader.load(str(shadow_urdf_path(wrist=wrist)))
    joints = robot.get_active_joints()
    names = [j.name for j in joints]
    assert len(joints) == n and sorted(names) == sorted(JOINT_NAMES if wrist else FINGER_JOINT_NAMES)
    for j in joints:
        j.set_drive_properties(stiffness=50.0, damping=2.0, force_limit=10.0)
        j.set_drive_target(0.0)
    target = 0.8
    k = names.index("FFJ3")
    joints[k].set_drive_target(target)
    for _ in range(1000):  # 2 s
        robot.set_qf(robot.compute_passive_force(gravity=True, coriolis_and_centrifugal=True))
        scene.step()
    qpos = robot.get_qpos()
    assert abs(qpos[k] - target) < 0.02
    others = np.delete(qpos, k)
    assert np.abs(others).max() < 0.05


def test_pytorch_kinematics_and_yourdfpy_agree():
    pk = pytest.importorskip("pytorch_kinematics")
    yourdfpy = pytest.importorskip("yourdfpy")
    model = HandModel.shadow(wrist=True, dtype=torch.float64, num_surface_points=64)
    q = model.random_q(4, seed=0)
    st = model.forward(q)
    ours = torch.linalg.solve(st.link_pose("palm")[:, None], st.link_poses)
    chain = pk.build_chain_from_urdf(shadow_urdf_path(wrist=True).read_text()).to(dtype=torch.float64)
    cols = [model.joint_names.index(n) for n in chain.get_joint_parameter_names()]
    fk = chain.forward_kinematics(q[:, cols])
    palm = fk["palm"].get_matrix()
    u = yourdfpy.URDF.load(str(shadow_urdf_path(wrist=True)))
    assert sorted(u.actuated_joint_names) == sorted(JOINT_NAMES)
    u.update_cfg({n: float(q[0, model.joint_names.index(n)]) for n in u.actuated_joint_names})
    for name in ("fftip", "mfdistal", "rfmiddle", "lftip", "lfmetacarpal", "thtip", "thhub", "forearm"):
        theirs = torch.linalg.solve(palm, fk[name].get_matrix())
        assert (theirs[:, :3, 3] - ours[:, model.link_index(name), :3, 3]).abs().max() < 1e-6, name
        y = u.get_transform(name, "palm")
        np.testing.assert_allclose(y, ours[0, model.link_index(name)].numpy(), atol=1e-6)


def test_from_urdf_reference_and_shipped(shadow_urdf_reference):
    ours = HandModel.shadow(dtype=torch.float64, num_surface_points=64)
    q = ours.random_q(6, seed=1)
    for path in (shadow_urdf_reference, shadow_urdf_path(), shadow_urdf_path(wrist=True)):
        other = HandModel.from_urdf(path, dtype=torch.float64, num_surface_points=64)
        assert other.joint_names == list(FINGER_JOINT_NAMES)
        a, b = ours.forward(q), other.forward(q)
        assert (a.keypoints - b.keypoints).abs().max() < 1e-6
        assert (a.surface_points - b.surface_points).abs().max() < 1e-6
    ref = HandModel.from_urdf(shadow_urdf_reference)
    assert any(v["filename"].endswith(".obj") and v["link"] == "palm" for v in ref.visual_meshes)


def test_from_urdf_strips_prefix_and_reports_errors(tmp_path):
    text = shadow_urdf_path(wrist=True).read_text()
    for name in list(JOINT_NAMES) + ["palm", "forearm", "wrist", "ffknuckle", "ffproximal", "ffdistal", "thbase"]:
        text = text.replace(f'"{name}"', f'"rh_{name}"')
    (tmp_path / "rh.urdf").write_text(text)
    m = HandModel.from_urdf(tmp_path / "rh.urdf", wrist=True)
    assert m.num_joints == 24 and "palm" in m.link_names
    with pytest.raises(TouchgraspError, match="no such URDF"):
        HandModel.from_urdf(tmp_path / "missing.urdf")
    (tmp_path / "bad.urdf").write_text("<robot><link name='a'/></robot")
    with pytest.raises(TouchgraspError, match="bad.urdf"):
        HandModel.from_urdf(tmp_path / "bad.urdf")
    broken = shadow_urdf_path().read_text().replace('name="THJ3"', 'name="XXJ3"')
    (tmp_path / "broken.urdf").write_text(broken)
    with pytest.raises(TouchgraspError, match="XXJ3"):
        HandModel.from_urdf(tmp_path / "broken.urdf")
    with pytest.raises(TouchgraspError, match="wrist"):
        HandModel.from_urdf(shadow_urdf_path(), wrist=True)


def test_write_urdf_refuses_overwrite(tmp_path):
    out = write_urdf(tmp_path / "h.urdf")
    assert out.read_text() == urdf_text()
    with pytest.raises(TouchgraspError, match="exists"):
        write_urdf(out)
    write_urdf(out, wrist=True, overwrite=True, visuals=True)
    assert "<visual>" in out.read_text() and 'name="WRJ2" type="revolute"' in out.read_text()


def test_cli_hand(tmp_path):
    from touchgrasp.cli import cli

    r = CliRunner().invoke(cli, ["hand", "info"])
    assert r.exit_code == 0 and "FFJ4" in r.output and "thumb_distal" in r.output
    out = tmp_path / "h.urdf"
    assert CliRunner().invoke(cli, ["hand", "write-urdf", str(out)]).exit_code == 0
    r = CliRunner().invoke(cli, ["hand", "write-urdf", str(out)])
    assert r.exit_code == 2 and "exists" in r.output
    assert CliRunner().invoke(cli, ["hand", "write-urdf", "--help"]).exit_code == 0
