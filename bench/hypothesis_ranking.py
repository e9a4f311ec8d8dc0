"""How much of the grasp network's force closure is lost in picking: its hypotheses ranked.

For each item of a split the network sees INPUTS draws of the object (each a fresh rotation about
gravity and point sample: the evaluation dataset with seeds 0 … INPUTS-1) and gives K hypotheses
each. Every hypothesis gets the per-grasp metrics of touchgrasp.quality.metrics (QM, DoC) and the
training losses (GraspObjective, with the force-closure energy). The script reports, per number
of inputs, the QM>0 rate and Mean DoC of one pick per item by each rule:

- ``any``: the share of items where some hypothesis has QM > 0 (the ceiling of any ranking);
- ``score head``: the network's own pick (highest log-softmax score over the pooled hypotheses);
- ``<term>``: the lowest value of a loss term (computed on the object's mesh and areas);
- ``cloud attraction``: the lowest attraction on the network's own input cloud
  (touchgrasp.models.pick, ``predict_batch(pick="attraction")``), the one rule here that needs
  no mesh;
- ``cloud QM``: the highest force-closure ε on the input cloud (``pick="qm"``), also mesh-free;
- ``learned (...)``: a classifier of QM > 0 (scikit-learn logistic regression or gradient
  boosting) fitted on the training split's hypotheses (``--fit-split``) from the network's
  pooled features + the hypothesis's pose, from the loss terms, or from both.

    python bench/hypothesis_ranking.py --weights toolkit/models/weights/grasp.safetensors --inputs 4
"""
from __future__ import annotations

import argparse
import numpy as np
import torch

TERMS = ("attraction", "contact", "force_closure", "penetration", "repulsion", "total")


def collect(model, ck, split: str, inputs: int, observation: str) -> dict[str, np.ndarray]:
    """Per hypothesis: item, input, score log-probability, QM, DoC, loss terms, features."""
    from touchgrasp.models.evaluate import GraspScorer, _eval_dataset, _loader
    from touchgrasp.models.losses import GraspObjective, to_mesh_frame
    from touchgrasp.models.pick import HypothesisPicker

    captured = {}
    hook = model.scorer.register_forward_hook(lambda m, i, o: captured.__setitem__("g", i[0].detach()))
    rows: dict[str, list] = {k: [] for k in ("item", "input", "logp", "qm", "doc", "terms", "features", "cloud",
                                             "cloud_qm")}
    scorer = objective = None
    picker, qm_picker = HypothesisPicker("attraction"), HypothesisPicker("qm")
    for s in range(inputs):
        ds, _ = _eval_dataset(ck, split, observation, s, None, 0)
        if scorer is None:
            scorer = GraspScorer(ds)
            loss_cfg = dict(ck["config"]["loss"])
            loss_cfg["force_closure"] = max(float(loss_cfg.get("force_closure", 0.0)), 1e-12)  # computed, not used
            objective = GraspObjective(ds, loss_cfg, "cpu")
        for batch in _loader(ds, 16):
            with torch.no_grad():
                out = model(batch["points"], batch["normals"], batch["touch"])
                res = objective(out, batch)
                cloud = picker.values(out, batch["points"], batch["touch"])
                cqm = -qm_picker.values(out, batch["points"], batch["touch"], batch["normals"])
            R, T = to_mesh_frame(out["R"].float(), out["T"].float(), batch["rotation_z"], batch["centre"])
            logp = torch.log_softmax(out["score"].float(), -1)
            for b in range(R.shape[0]):
                item = int(batch["item_index"][b])
                m = scorer.score(item, out["q"][b], R[b], T[b])
                for k in range(R.shape[1]):
                    rows["item"].append(item)
                    rows["input"].append(s)
                    rows["logp"].append(float(logp[b, k]))
                    rows["qm"].append(float(m["qm"][k]))
                    rows["doc"].append(float(m["doc_cm"][k]))
                    rows["cloud"].append(float(cloud[b, k]))
                    rows["cloud_qm"].append(float(cqm[b, k]))
                    rows["terms"].append([float(res[t][b, k]) for t in TERMS])
                    pose = torch.cat([out["q"][b, k], out["rot6d"][b, k], out["T"][b, k] * 10]).numpy()
                    rows["features"].append(np.concatenate([captured["g"][b].numpy(), pose]))
    hook.remove()
    return {k: np.asarray(v) for k, v in rows.items()}


def pick_rate(d: dict, value: np.ndarray, inputs: int) -> tuple[float, float, float]:
    """(QM>0 rate, Mean DoC, mean QM) of each item's hypothesis with the lowest ``value`` among
    its first ``inputs`` inputs."""
    hits, docs, qms = [], [], []
    for item in np.unique(d["item"]):
        idx = np.where((d["item"] == item) & (d["input"] < inputs))[0]
        j = idx[np.argmin(value[idx])]
        hits.append(d["qm"][j] > 0)
        docs.append(d["doc"][j])
        qms.append(max(float(np.nan_to_num(d["qm"][j], nan=-1.0)), 0.0))  # as mean_qm_clipped
    return float(np.mean(hits)), float(np.mean(docs)), float(np.mean(qms))


def closing_value(d: dict) -> np.ndarray:
    """The ``closing`` pick rule's order as one value: closing hypotheses by cloud attraction,
    then the rest by the score head (pick.HypothesisPicker("closing"))."""
    return np.where(d["cloud_qm"] > 0, d["cloud"], 1e6 - d["logp"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="toolkit/models/weights/grasp.safetensors",
                    help="grasp checkpoint, run folder or weights file (with a score head)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--fit-split", default="train", help="split the learned rankers are fitted on")
    ap.add_argument("--inputs", type=int, default=4)
    ap.add_argument("--observation", default="full")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--report-fit", action="store_true",
                    help="also print the fixed rules on the fit split (to choose a rule away from --split)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from touchgrasp.models.train import model_from_checkpoint

    model, ck = model_from_checkpoint(a.weights)
    if model.scorer is None:
        raise SystemExit(f"{a.weights}: the network has no score head")
    test = collect(model, ck, a.split, a.inputs, a.observation)
    fit = collect(model, ck, a.fit_split, a.inputs, a.observation)
    rules: dict[str, np.ndarray] = {"score head": -test["logp"]}
    for i, t in enumerate(TERMS):
        rules[f"lowest {t}"] = test["terms"][:, i]
    rules["lowest cloud attraction"] = test["cloud"]
    rules["highest cloud QM"] = -test["cloud_qm"]
    rules["cloud closure, then cloud attraction"] = closing_value(test)
    if a.report_fit:
        print(f"fixed rules on the fit split ({a.fit_split}, {len(np.unique(fit['item']))} items):")
        fixed = {"score head": -fit["logp"], **{f"lowest {t}": fit["terms"][:, i] for i, t in enumerate(TERMS)},
                 "lowest cloud attraction": fit["cloud"], "highest cloud QM": -fit["cloud_qm"],
                 "cloud closure, then cloud attraction": closing_value(fit)}
        for name, v in fixed.items():
            rate, doc, qm = pick_rate(fit, v, 1)
            print(f"  {name}: QM>0 {100 * rate:.1f} %, Mean DoC {doc:.3f} cm, mean QM {qm:.3f}")
    sets = {"features + pose": "features", "loss terms": "terms"}
    for name, key in sets.items():
        for kind, clf in (("logistic", make_pipeline(StandardScaler(), LogisticRegression(C=0.1, max_iter=2000))),
                          ("boosting", HistGradientBoostingClassifier(max_iter=200, learning_rate=0.05, random_state=0))):
            clf.fit(fit[key], fit["qm"] > 0)
            rules[f"learned {kind} ({name})"] = -clf.predict_proba(test[key])[:, 1]
    both_fit = np.concatenate([fit["features"], fit["terms"]], 1)
    both = np.concatenate([test["features"], test["terms"]], 1)
    clf = make_pipeline(StandardScaler(), LogisticRegression(C=0.1, max_iter=2000)).fit(both_fit, fit["qm"] > 0)
    rules["learned logistic (both)"] = -clf.predict_proba(both)[:, 1]
    items = len(np.unique(test["item"]))
    K = int(np.sum((test["item"] == test["item"][0]) & (test["input"] == 0)))
    print(f"{a.weights}, {a.split} split, {a.observation} clouds: {items} items x {a.inputs} inputs x K = {K}; "
          f"learned rankers fitted on {a.fit_split} ({len(fit['qm'])} hypotheses, {100 * np.mean(fit['qm'] > 0):.1f} % QM>0)")
    print("| pick | inputs | QM>0 | Mean DoC (cm) | mean QM |")
    print("|---|---:|---:|---:|---:|")
    for n in sorted({1, a.inputs}):
        sel = test["input"] < n
        anyq = np.mean([np.any(test["qm"][sel & (test["item"] == i)] > 0) for i in np.unique(test["item"])])
        print(f"| any hypothesis (ceiling) | {n} | {100 * anyq:.1f} % | - | - |")
        for name, v in rules.items():
            rate, doc, qm = pick_rate(test, v, n)
            print(f"| {name} | {n} | {100 * rate:.1f} % | {doc:.3f} | {qm:.3f} |")


if __name__ == "__main__":
    main()
