"""`touchgrasp demo` end to end on a small setting; every output read back with an independent
reader (plain pxr, rerun's .rrd reader, json, numpy, matplotlib's PNG reader)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from touchgrasp.cli import cli

pytest.importorskip("sapien")

STAGES = ("object", "grasps", "evaluate", "export", "review", "picture")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    args = ["demo", "--out", str(out), "--num", "2", "--steps", "30", "--seed", "0", "--quiet"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output + (repr(r.exception) if r.exception else "")
    return out, r.output, args


def test_summary_table_lists_every_stage_run(demo):
    _, text, _ = demo
    rows = {line.split()[0]: line for line in text.splitlines() if line.split() and line.split()[0] in STAGES}
    assert set(rows) == set(STAGES), text
    assert not any("skipped" in row for row in rows.values()), text


def test_object_file(demo):
    from pxr import Usd, UsdGeom

    out, _, _ = demo
    st = Usd.Stage.Open(str(out / "object.usda"))
    mesh = UsdGeom.Mesh(st.GetPrimAtPath("/Object/Mesh"))
    fam = "touchgrasp:area:use"
    subsets = UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.face, fam)
    names = {s.GetPrim().GetAttribute("touchgrasp:areaName").Get() for s in subsets}
    assert {"trigger", "handle"} <= names
    ok, why = UsdGeom.Subset.ValidateFamily(mesh, UsdGeom.Tokens.face, fam)
    assert ok, why


def test_grasps_and_report_agree(demo):
    out, _, _ = demo
    z = np.load(out / "grasps.npz", allow_pickle=False)
    assert z["q"].shape[0] == 2 and np.isfinite(z["q"]).all()
    assert str(z["task"]) == "use" and str(z["object"]) == "electric_drill_000"
    report = json.loads((out / "report.json").read_text())
    assert report["schema"].startswith("touchgrasp.sim.report/")
    assert [g["index"] for g in report["grasps"]] == [0, 1]
    assert report["grasp_set"]["num_grasps"] == 2
    assert (out / "report.csv").read_text().count("\n") == 3  # header + 2 rows


def test_scene_follows_the_grasps(demo):
    import torch
    from pxr import Usd, UsdGeom, UsdPhysics

    from touchgrasp.hand import HandModel

    out, _, _ = demo
    z = np.load(out / "grasps.npz", allow_pickle=False)
    st = Usd.Stage.Open(str(out / "scene.usda"))
    vset = st.GetDefaultPrim().GetVariantSets().GetVariantSet("grasp")
    assert vset.GetVariantNames() == ["g000", "g001"]
    assert st.GetPrimAtPath("/World/Hand").HasAPI(UsdPhysics.ArticulationRootAPI)
    source = st.GetPrimAtPath("/World/Contacts").GetAttribute("touchgrasp:contactSource").Get()
    assert source in ("simulation", "analytic")
    model = HandModel.shadow(dtype=torch.float64)
    assert list(z["joint_names"]) == model.joint_names
    poses = model.forward(torch.as_tensor(z["q"], dtype=torch.float64), torch.as_tensor(z["R"], dtype=torch.float64),
                          torch.as_tensor(z["T"], dtype=torch.float64)).link_poses.numpy()
    grasp_time = 2.0 * st.GetTimeCodesPerSecond()
    for i in range(2):
        vset.SetVariantSelection(f"g{i:03d}")
        cache = UsdGeom.XformCache(Usd.TimeCode(grasp_time))
        prim = st.GetPrimAtPath("/World/Hand/forearm/wrist/palm/ffknuckle/ffproximal/ffmiddle/ffdistal")
        M = np.array(cache.GetLocalToWorldTransform(prim)).T
        np.testing.assert_allclose(M, poses[i, model.link_index("ffdistal")], atol=1e-5)


def test_review_carries_the_report(demo):
    import rerun.chunk as rc

    out, _, _ = demo
    report = json.loads((out / "report.json").read_text())
    rows = {}
    for chunk in rc.RrdReader(out / "review.rrd").stream():
        rb = chunk.to_record_batch()
        if "grasp" in rb.schema.names:
            idx = rb.column("grasp").to_pylist()
            for name in rb.schema.names:
                if name.startswith("Scalars:"):
                    for k, v in zip(idx, rb.column(name).to_pylist()):
                        rows.setdefault(chunk.entity_path, {})[k] = v[0]
    assert "/analytic_contacts" in {c.entity_path for c in rc.RrdReader(out / "review.rrd").stream()}
    got = rows["/metrics/sim/success"]
    assert [got[i] for i in (0, 1)] == [float(g["success"]) for g in report["grasps"]]
    z = np.load(out / "grasps.npz", allow_pickle=False)
    for key in (k for k in z.files if k.startswith("metric/")):
        logged = rows["/metrics/" + key.split("/", 1)[1]]
        np.testing.assert_allclose([logged[0], logged[1]], z[key], rtol=1e-6)


def test_picture(demo):
    import matplotlib.image as mpimg

    out, _, _ = demo
    img = mpimg.imread(out / "best_grasp.png")
    assert img.shape[:2] == (600, 1200)
    rgb = img[..., :3].reshape(-1, 3)
    assert (rgb.std(axis=0) > 0.05).all()
    # the trigger's area colour (the store palette's first colour, shaded) and the hand's skin tone
    reddish = (rgb[:, 0] > 0.5) & (rgb[:, 1] < 0.45) & (rgb[:, 2] < 0.4)
    skin = (rgb[:, 0] > 0.55) & (rgb[:, 1] > 0.45) & (rgb[:, 2] > 0.35) & (rgb[:, 0] - rgb[:, 2] > 0.12)
    assert reddish.sum() > 30 and skin.sum() > 200


def test_rerun_refuses_to_overwrite(demo):
    out, _, args = demo
    before = (out / "grasps.npz").read_bytes()
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 2 and "--force" in r.output
    assert (out / "grasps.npz").read_bytes() == before


def test_a_refused_object_or_task_leaves_no_folder(tmp_path):
    for extra, words in ((["--object", "spaceship"], "no bundled object"), (["--task", "grab"], "grab")):
        out = tmp_path / extra[1]
        r = CliRunner().invoke(cli, ["demo", "--out", str(out), "--num", "2", "--quiet", *extra])
        assert r.exit_code != 0 and words in r.output, r.output
        assert not out.exists()


def test_auto_planner_reads_only_the_protocols_qm(tmp_path, monkeypatch):
    """A stored row of more contacts a part (eval-model --contacts-per-part) reads higher QM: it does
    not open the gate, a row of the protocol's one contact a part does."""
    import json

    import torch
    from safetensors.torch import save_file

    from touchgrasp.cli import demo
    from touchgrasp.models import weights

    key = {"split": "test", "observation": "full", "codes": "ground truth"}
    good = {"mean_doc_cm": 0.5, "qm_positive_rate": 0.9}
    bad = {"mean_doc_cm": 0.5, "qm_positive_rate": 0.7}
    for rows, want in (([dict(key, qm_contacts_per_part=4, metrics=good)], False),
                       ([dict(key, qm_contacts_per_part=4, metrics=good), dict(key, metrics=bad)], False),
                       ([dict(key, qm_contacts_per_part=4, metrics=bad), dict(key, qm_contacts_per_part=1, metrics=good)], True)):
        path = tmp_path / f"grasp{len(rows)}{want}.safetensors"
        save_file({"w": torch.zeros(1)}, str(path), metadata={"metrics": json.dumps(rows)})
        monkeypatch.setattr(weights, "shipped", lambda kind, p=path: p)
        assert demo._network_trained() is want, rows


def test_auto_planner_takes_the_network_only_when_it_reaches_the_seed_row():
    """The shipped weights carry their test-split figures (read here with plain safetensors);
    `--planner auto` runs the network only when the raw full-cloud row reaches the seed's."""
    import json

    from safetensors import safe_open

    from touchgrasp.cli import demo
    from touchgrasp.models import weights

    with safe_open(str(weights.shipped("grasp")), "pt") as f:
        rows = json.loads(f.metadata().get("metrics", "[]") or "[]")
    raw = [r["metrics"] for r in rows if (r.get("split"), r.get("observation"), r.get("codes")) == ("test", "full", "ground truth")]
    good = bool(raw) and raw[0]["mean_doc_cm"] <= 1.06 and raw[0]["qm_positive_rate"] >= 0.8
    assert demo._network_available()
    assert demo._network_trained() == good
