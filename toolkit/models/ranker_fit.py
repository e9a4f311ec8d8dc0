"""Fitting the learned pick (touchgrasp.models.ranker) on simulated hypotheses, and its cross-validation.

The training data are pairs of folders: grasp sets written by the evaluation with clearing, one per
item, each hypothesis carrying its ``pick_<feature>`` values and its mesh metrics, and the
simulation of every one of their grasps::

    touchgrasp eval-model WEIGHTS --data BUNDLE --clear 1 --jitter 0 --pick score --grasps-out G
    touchgrasp evaluate G -o S                      # every grasp, not --first
    python -m touchgrasp.models.ranker_fit cv G1:S1 G2:S2 ... [--code]
    python -m touchgrasp.models.ranker_fit fit G1:S1 G2:S2 ... -o pick.safetensors [--code]

The sets record the clouds' observation and the network's fingerprint (GraspSet.provenance), and
the model takes both from them; sets written before they did need ``--network WEIGHTS`` (and
``--observation partial`` for single views). Given, both must agree with what the sets record.

Labels: the grasp's SAPIEN success, and (``--code``) the set's ``code_satisfaction`` metric (mesh).
Each simulation report must be of the very set file (its ``grasps_sha256``), so labels cannot be
paired with other grasps. ``cv`` holds out one pair (a bundle of objects) per fold, fits on the
others and reports the held-out picks against each item's score-head pick (the network's own;
its lowest stored ``pick_score``, whatever order the sets were written in): wins, losses and a
one-sided sign test, with the mean code satisfaction and QM>0 of both.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from touchgrasp.errors import TouchgraspError
from touchgrasp.io import file_sha256
from touchgrasp.models.ranker import (FEATURES, OBSERVATIONS, LearnedPick, RankerError, TreeEnsemble, network_fingerprint,
                                      sanitise)


# what the sets' provenance (evaluate.network_provenance) must agree on (one model is of one network's
# hypotheses of one kind of cloud), and what a fit records of the rest
AGREEING = ("observation", "network_sha256")
PROVENANCE = AGREEING + ("network", "input_jitter_mm", "codes")


def training_table(pairs: list[tuple[str, str]]) -> dict[str, np.ndarray]:
    """One row per hypothesis of the sets of every (grasp folder, simulation folder) pair: ``X``
    [n,F] its FEATURES, ``success`` [n] (bool), ``code`` [n] its code satisfaction, ``qm`` [n] its
    ε (mesh), ``item`` [n] its item (``<pair number>:<object>__<task>``), ``index`` [n] its place in the
    set, ``group`` [n] the pair it came from; ``K`` the hypotheses per set (one number for all).
    Refuses sets that are not of cleared hypotheses, lack the values, or whose simulation report is
    of another file, of some grasps only, or has errors."""
    from touchgrasp.grasps import GraspSet

    cols: dict[str, list] = {k: [] for k in ("X", "success", "code", "qm", "item", "index", "group")}
    sizes: set[int] = set()
    # {provenance name: {value: the first file recording it}}, "" for the sets that record none
    provenance: dict[str, dict[str, str]] = {k: {} for k in PROVENANCE}
    for g, (sets, sims) in enumerate(pairs):
        files = sorted(Path(sets).glob("*.npz"))
        if not files:
            raise RankerError(f"{sets}: no grasp sets")
        for f in files:
            gs = GraspSet.load(f)
            missing = [k for k in FEATURES if f"pick_{k}" not in gs.metrics]
            if missing:
                raise RankerError(f"{f}: no learned-pick values ({', '.join('pick_' + k for k in missing)}); write the "
                                  "sets with the evaluation's clearing (eval-model --clear MM --grasps-out)")
            for k in ("code_satisfaction", "qm"):
                if k not in gs.metrics:
                    raise RankerError(f"{f}: no {k!r} metric")
            if "+clear" not in gs.method:  # the rule is for the planner's cleared hypotheses
                raise RankerError(f"{f}: method {gs.method!r} is not of cleared hypotheses (+clear)")
            sizes.add(len(gs))
            for k in PROVENANCE:
                provenance[k].setdefault(gs.provenance.get(k, ""), str(f))
            report = Path(sims) / f"{f.stem}.json"
            if not report.is_file():
                raise RankerError(f"{report}: no simulation report for {f} (run touchgrasp evaluate {sets} -o {sims})")
            try:
                rep = json.loads(report.read_text(encoding="utf-8"))
            except ValueError as e:
                raise RankerError(f"{report}: not a JSON simulation report ({e})") from None
            if rep.get("grasps_sha256") != file_sha256(f):
                raise RankerError(f"{report}: simulated another file than {f} (grasps_sha256 differs)")
            rows = rep.get("grasps", [])
            if [r.get("index") for r in rows] != list(range(len(gs))):
                raise RankerError(f"{report}: simulated grasps {[r.get('index') for r in rows]} of {len(gs)}; "
                                  "every grasp is needed (run without --first)")
            # a grasp the simulation could not run is no failure of the grasp: not a label
            bad = [r["index"] for r in rows if r.get("error") or "success" not in r]
            if bad:
                raise RankerError(f"{report}: grasps {bad} have no outcome (simulation errors); simulate them again")
            cols["X"].append(np.stack([np.asarray(gs.metrics[f"pick_{k}"], dtype=np.float64) for k in FEATURES], 1))
            cols["success"].append(np.array([bool(r["success"]) for r in rows]))
            cols["code"].append(np.asarray(gs.metrics["code_satisfaction"], dtype=np.float64))
            cols["qm"].append(np.asarray(gs.metrics["qm"], dtype=np.float64))
            cols["item"] += [f"{g}:{f.stem}"] * len(gs)  # pair number: folders of two pairs may share names
            cols["index"].append(np.arange(len(gs)))
            cols["group"].append(np.full(len(gs), g))
    if len(sizes) != 1:  # the score value is a log-softmax over the input's hypotheses
        raise RankerError(f"sets of {sorted(sizes)} hypotheses: the training data need one number per input")
    out = {k: (np.concatenate(v) if k != "item" else np.array(v)) for k, v in cols.items()}
    out["X"] = sanitise(out["X"])
    out["K"] = np.array(sizes.pop())
    out["provenance"] = provenance
    return out


def recorded(table: dict, name: str, given: bool = False) -> tuple[str | None, str | None]:
    """(the value the sets record for provenance ``name`` of AGREEING, the first file recording it),
    (None, None) where none records it. Refuses sets that record two values, and a mix of sets
    that record it and sets that do not (written before sets recorded it) unless the flag for it
    was ``given``: the flag then speaks for the sets without a record."""
    seen = table.get("provenance", {}).get(name, {})
    values = {v: f for v, f in seen.items() if v}
    if len(values) > 1:
        (a, fa), (b, fb) = list(values.items())[:2]
        raise RankerError(f"the sets record two {name} values ({a!r} in {fa}, {b!r} in {fb}); fit one model "
                          f"per {'network' if name == 'network_sha256' else name}")
    if values and "" in seen and not given:
        flag = "--network WEIGHTS" if name == "network_sha256" else "--observation"
        raise RankerError(f"{seen['']} does not record its {name}, {next(iter(values.values()))} does: give {flag} "
                          "for the sets without a record")
    return next(iter(values.items()), (None, None))


def described(table: dict, name: str) -> list[str]:
    """The distinct values the sets record for provenance ``name`` (what they were made with), sorted."""
    return sorted(v for v in table.get("provenance", {}).get(name, {}) if v)


def fit(table: dict, code: bool = False, seed: int = 0, observation: str | None = None, network=None, *,
        network_model=None) -> LearnedPick:
    """The learned pick fitted on ``table`` (training_table): a classifier of success and, with
    ``code``, a regressor of code satisfaction (scikit-learn's HistGradientBoosting, its default
    settings, ``random_state`` = ``seed``), for clouds of ``observation`` and the hypotheses of
    the grasp network ``network`` (its weights file; ``network_model``: that network, where the
    caller has read it) only. Both default to what the sets record (GraspSet.provenance; sets
    without any record: full clouds, any network of their K); given, they must agree with the
    record, and speak for sets without one."""
    import sklearn
    from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor

    if observation is not None and observation not in OBSERVATIONS:
        raise RankerError(f"observation {observation!r}: one of {', '.join(OBSERVATIONS)}")
    rec_obs, obs_file = recorded(table, "observation", given=observation is not None)
    if rec_obs is not None and rec_obs not in OBSERVATIONS:
        raise RankerError(f"{obs_file}: sets of {rec_obs!r} clouds; the learned pick is fitted on one of "
                          f"{', '.join(OBSERVATIONS)} (eval-model --observation)")
    if observation is not None and rec_obs is not None and observation != rec_obs:
        raise RankerError(f"{obs_file}: hypotheses of {rec_obs} clouds, not {observation} (--observation)")
    observation = observation or rec_obs or "full"
    rec_sha, sha_file = recorded(table, "network_sha256", given=network is not None)
    if network is not None:  # the API may leave it out: such a model applies to any network of its K
        net = network_model if network_model is not None else grasp_network(network)
        if int(net.K) != int(table["K"]):
            raise RankerError(f"{network}: a network of {net.K} hypotheses per input, the sets hold {int(table['K'])}: "
                              "not the network whose hypotheses they are")
        sha = network_fingerprint(net)
        if rec_sha is not None and sha != rec_sha:
            raise RankerError(f"{network}: not the network of the sets' hypotheses ({sha_file} records fingerprint "
                              f"{rec_sha[:12]}, this network is {sha[:12]})")
    y = table["success"].astype(int)
    if len(set(y.tolist())) < 2:
        raise RankerError("the training data need both simulated successes and failures")
    models = {"success": TreeEnsemble.from_sklearn(HistGradientBoostingClassifier(random_state=seed).fit(table["X"], y))}
    if code:
        code_nan = np.nan_to_num(table["code"], nan=0.0)
        models["code"] = TreeEnsemble.from_sklearn(HistGradientBoostingRegressor(random_state=seed).fit(table["X"], code_nan))
    training = {"hypotheses": int(len(y)), "items": int(len(set(table["item"].tolist()))),
                "hypotheses_per_input": int(table["K"]),
                "success_rate": float(y.mean()), "seed": int(seed), "scikit_learn": sklearn.__version__,
                "estimator": "HistGradientBoosting (default settings)", "labels": sorted(models),
                "observations": [observation]}
    for k in ("input_jitter_mm", "codes"):  # what the sets were made with, where they say
        if described(table, k):
            training[k] = described(table, k)
    if network is not None:
        training.update(network=str(network), network_sha256=sha)
    elif rec_sha is not None:  # the names the sets give it (one network may be named several ways)
        training.update(network=", ".join(described(table, "network")) or "?", network_sha256=rec_sha)
    return LearnedPick(models, FEATURES, training)


def grasp_network(path):
    """The grasp network of a weights file, checkpoint or run folder (``--network``), refusing others."""
    from touchgrasp.models.train import model_from_checkpoint

    try:
        net, ck = model_from_checkpoint(path)
    except TouchgraspError:
        raise
    except Exception as e:  # a foreign or truncated file
        raise RankerError(f"{path}: not a readable grasp network ({e})") from None
    if ck["config"]["model"]["kind"] != "grasp":
        raise RankerError(f"{path}: a {ck['config']['model']['kind']} network, not a grasp network (--network)")
    return net


def first_by(utility: np.ndarray, table: dict, rows: np.ndarray) -> dict[str, int]:
    """{item: the row (into ``table``) of its highest utility} over ``rows``; ties to the lower index."""
    best: dict[str, int] = {}
    for r in rows[np.lexsort((table["index"][rows], -utility))]:  # highest first, ties by set order
        best.setdefault(str(table["item"][r]), int(r))
    return best


def cross_validate(table: dict, code: bool = False, seed: int = 0) -> dict:
    """Each group (pair) held out in turn: the held-out items' picks of a model fitted on the
    other groups, against each item's score-head pick (its lowest ``score`` value, ties to the
    set's order)."""
    from touchgrasp.models.compare import sign_test

    groups = sorted(set(table["group"].tolist()))
    if len(groups) < 2:
        raise RankerError("cross-validation needs two or more training pairs")
    picked: dict[str, int] = {}
    for g in groups:
        test = table["group"] == g
        train = {k: (v[~test] if isinstance(v, np.ndarray) and v.ndim else v) for k, v in table.items()}
        model = fit(train, code, seed)
        picked.update(first_by(model.utility(table["X"][test]), table, np.nonzero(test)[0]))
    # the baseline is the score head's pick (the lowest score value), whatever order the sets have
    own = first_by(-table["X"][:, FEATURES.index("score")], table, np.arange(len(table["X"])))
    items = sorted(own)
    s = table["success"]
    wins = sum(bool(s[picked[i]]) and not bool(s[own[i]]) for i in items)
    losses = sum(bool(s[own[i]]) and not bool(s[picked[i]]) for i in items)
    ceiling = {}
    for r in range(len(s)):
        ceiling[str(table["item"][r])] = ceiling.get(str(table["item"][r]), False) or bool(s[r])

    def mean(key, rows, f=lambda v: v):
        return float(np.nanmean([f(table[key][r]) for r in rows]))

    return {"items": len(items), "learned": sum(bool(s[picked[i]]) for i in items), "own": sum(bool(s[own[i]]) for i in items),
            "wins": wins, "losses": losses, "p": sign_test(wins, losses), "ceiling": sum(ceiling.values()),
            "changed": sum(picked[i] != own[i] for i in items),
            "code_learned": mean("code", [picked[i] for i in items]), "code_own": mean("code", [own[i] for i in items]),
            "qm_pos_learned": mean("qm", [picked[i] for i in items], lambda v: float(v > 0)),
            "qm_pos_own": mean("qm", [own[i] for i in items], lambda v: float(v > 0))}


def _pairs(specs: list[str]) -> list[tuple[str, str]]:
    out = []
    for s in specs:
        if ":" not in s:
            raise TouchgraspError(f"{s!r}: give GRASPS:SIMULATION (two folders, a colon between)")
        g, sim = s.split(":", 1)
        for d in (g, sim):
            if not Path(d).is_dir():
                raise TouchgraspError(f"{d}: no such folder")
        out.append((g, sim))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["fit", "cv"])
    ap.add_argument("pairs", nargs="+", metavar="GRASPS:SIMULATION",
                    help="an evaluation's --grasps-out folder (written with --clear) and its simulation of every grasp")
    ap.add_argument("--code", action="store_true", help="weigh the hold by a model of code satisfaction")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--out", help="fit: the model file to write (safetensors)")
    ap.add_argument("--note", default="", help="fit: what the data are (stored with the model, e.g. their seeds)")
    ap.add_argument("--force", action="store_true", help="fit: replace --out")
    ap.add_argument("--network", help="fit: the grasp weights whose hypotheses the sets hold (required where the sets "
                    "do not record their network's fingerprint; checked against it where they do); the model is then "
                    "refused for any other network")
    ap.add_argument("--observation", choices=OBSERVATIONS, help="fit: the clouds the sets were evaluated on "
                    "(eval-model --observation; default: what the sets record, else full), the only ones the model is "
                    "then used on")
    a = ap.parse_args(argv)
    net = None  # the --network, read once
    try:
        if a.mode == "cv" and (a.out or a.note or a.force or a.observation or a.network):
            raise TouchgraspError("-o, --note, --force, --observation and --network are for fit; cv writes nothing")
        if a.mode == "fit":  # refuse before the work, not after it
            from touchgrasp.io import check_writable

            if not a.out:
                raise TouchgraspError("fit needs -o OUT.safetensors")
            if a.network:
                if not Path(a.network).exists():
                    raise TouchgraspError(f"{a.network}: no such grasp network (--network)")
                net = grasp_network(a.network)  # readable, and a grasp network: before the data are read
            check_writable(a.out, a.force)
        table = training_table(_pairs(a.pairs))
        if a.mode == "fit" and not a.network and recorded(table, "network_sha256")[0] is None:
            first = next(iter(table["provenance"]["network_sha256"].values()))
            raise TouchgraspError(f"fit needs --network WEIGHTS, the grasp network whose hypotheses the sets hold: "
                                  f"{first} and the others do not record it")
        if a.mode == "cv":
            r = cross_validate(table, a.code, a.seed)
            print(f"{len(set(table['group'].tolist()))}-fold CV by folder, {r['items']} items: the learned pick "
                  f"{r['learned']} against the score head's pick's {r['own']} ({r['wins']} won, {r['losses']} lost, "
                  f"one-sided p = {r['p']:.2g}; {r['changed']} changed; ceiling {r['ceiling']}); code satisfaction "
                  f"{r['code_learned']:.3f} against {r['code_own']:.3f}; QM>0 (mesh) {100 * r['qm_pos_learned']:.1f} % "
                  f"against {100 * r['qm_pos_own']:.1f} %")
            print(json.dumps(r))
            return
        model = fit(table, a.code, a.seed, a.observation, a.network, network_model=net)
        model.training["data"] = a.note
        path = model.save(a.out, overwrite=a.force)
        print(f"{path}: {model.training['hypotheses']} hypotheses of {model.training['items']} items, "
              f"models {', '.join(sorted(model.models))}, {path.stat().st_size / 1024:.0f} KiB")
    except TouchgraspError as e:
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main()
