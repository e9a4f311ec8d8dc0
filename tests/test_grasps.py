"""GraspSet files: read back with plain numpy, refusals on bad input, no silent overwrite."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from touchgrasp.errors import GraspFileError, TouchgraspError
from touchgrasp.grasps import SCHEMA_VERSION, GraspSet

JOINTS = ["FFJ4", "FFJ3", "FFJ2"]


def grasp_set(n=4, **over):
    rng = np.random.default_rng(3)
    kw = dict(
        object="mug_000", task="drink", code="100,000,000,000,000,0|1000", joint_names=JOINTS,
        q=rng.uniform(-0.3, 0.3, size=(n, len(JOINTS))), R=Rotation.random(n, random_state=4).as_matrix(),
        T=rng.normal(size=(n, 3)) * 0.1, method="optimise/functional", seed=7,
        metrics={"qm": rng.uniform(size=n)},
    )
    kw.update(over)
    return GraspSet(**kw)


def test_saved_file_is_plain_npz_with_the_documented_keys(tmp_path):
    gs = grasp_set()
    path = gs.save(tmp_path / "g.npz")
    with np.load(path, allow_pickle=False) as z:
        assert int(z["schema_version"]) == SCHEMA_VERSION
        assert str(z["object"]) == "mug_000" and str(z["task"]) == "drink"
        assert int(z["code"]) == 1 << 19 | 1 << 3 and str(z["code_text"]) == "100,000,000,000,000,0|1000"
        assert [str(j) for j in z["joint_names"]] == JOINTS
        np.testing.assert_allclose(z["q"], gs.q)
        np.testing.assert_allclose(z["R"], gs.R)
        np.testing.assert_allclose(z["T"], gs.T)
        np.testing.assert_allclose(z["metric/qm"], gs.metrics["qm"])
    back = GraspSet.load(path)
    assert back.seed == 7 and back.method == "optimise/functional" and str(back.code) == str(gs.code)


def test_outputs_under_a_file_or_onto_a_folder_are_refused_before_writing(tmp_path):
    (tmp_path / "report.csv").write_text("x")
    with pytest.raises(TouchgraspError, match="report.csv is a file, not a folder"):
        grasp_set().save(tmp_path / "report.csv" / "sub" / "g.npz")
    (tmp_path / "out.npz").mkdir()
    with pytest.raises(TouchgraspError, match="out.npz: is a folder"):
        grasp_set().save(tmp_path / "out.npz", overwrite=True)


def test_no_overwrite_without_asking(tmp_path):
    path = grasp_set().save(tmp_path / "g.npz")
    before = path.read_bytes()
    with pytest.raises(TouchgraspError, match="g.npz: exists"):
        grasp_set(n=2).save(path)
    assert path.read_bytes() == before
    grasp_set(n=2).save(path, overwrite=True)
    assert len(GraspSet.load(path)) == 2


@pytest.mark.parametrize(
    "over,message",
    [
        (dict(q=np.zeros((4, 2))), "q must be"),
        (dict(T=np.zeros((3, 3))), "T must be"),
        (dict(R=np.zeros((4, 3, 2))), "R must be"),
        (dict(metrics={"qm": np.zeros(3)}), "metric 'qm'"),
        (dict(T=np.full((4, 3), np.nan)), "T has NaN"),
        (dict(R=np.tile(2 * np.eye(3), (4, 1, 1))), r"R\[0\] is not a rotation"),
        (dict(R=np.tile(np.diag([1.0, 1.0, -1.0]), (4, 1, 1))), "not a rotation"),
    ],
)
def test_invalid_sets_are_refused_with_the_problem(over, message):
    with pytest.raises(GraspFileError, match=message):
        grasp_set(**over)


def test_bad_files_name_the_file(tmp_path):
    with pytest.raises(GraspFileError, match="none.npz: no such grasp file"):
        GraspSet.load(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(GraspFileError, match="junk.npz: not an .npz grasp file"):
        GraspSet.load(junk)
    renamed = tmp_path / "report.npz"
    renamed.write_text('{"grasps": []}')  # not numpy's advice to unpickle it
    with pytest.raises(GraspFileError, match="report.npz: not an .npz grasp file") as e:
        GraspSet.load(renamed)
    assert "pickle" not in str(e.value)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(grasp_set().save(tmp_path / "whole.npz").read_bytes()[:100])
    with pytest.raises(GraspFileError, match="truncated.npz: not a readable"):
        GraspSet.load(truncated)
    old = tmp_path / "old.npz"
    np.savez(old, schema_version=np.array(SCHEMA_VERSION + 1), q=np.zeros((1, 3)))
    with pytest.raises(GraspFileError, match=f"old.npz: grasp-set schema version {SCHEMA_VERSION + 1}"):
        GraspSet.load(old)
    partial = tmp_path / "partial.npz"
    np.savez(partial, schema_version=np.array(SCHEMA_VERSION), q=np.zeros((1, 3)))
    with pytest.raises(GraspFileError, match="partial.npz: missing keys"):
        GraspSet.load(partial)


def test_an_empty_subset_is_an_empty_set(tmp_path):
    gs = grasp_set()
    empty = gs.subset([])
    assert len(empty) == 0 and empty.q.shape == (0, len(JOINTS)) and empty.metrics["qm"].shape == (0,)
    assert len(GraspSet.load(empty.save(tmp_path / "e.npz"))) == 0


def test_provenance_is_plain_text_read_back_and_kept_by_subsets(tmp_path):
    gs = grasp_set(provenance={"observation": "partial", "network_sha256": "ab" * 32})
    path = gs.save(tmp_path / "g.npz")
    with np.load(path, allow_pickle=False) as z:  # plain strings, readable without touchgrasp
        assert str(z["provenance/observation"]) == "partial" and str(z["provenance/network_sha256"]) == "ab" * 32
    back = GraspSet.load(path)
    assert back.provenance == {"observation": "partial", "network_sha256": "ab" * 32}
    assert back.subset([1, 0]).provenance == back.provenance
    assert GraspSet.load(grasp_set().save(tmp_path / "none.npz")).provenance == {}  # optional
    with pytest.raises(GraspFileError, match="provenance name 'a/b'"):
        grasp_set(provenance={"a/b": "x"})
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["provenance/observation"] = np.zeros(3)  # not one string
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(GraspFileError, match="bad.npz: provenance/observation must be one string"):
        GraspSet.load(tmp_path / "bad.npz")
