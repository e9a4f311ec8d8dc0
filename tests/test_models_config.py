"""Training configs: `base` inheritance (a config states what it changes from another)."""
from __future__ import annotations

import copy

import pytest
import yaml

from touchgrasp.models.config import CONFIG_DIR, ConfigError, bundled_names, load_config


def _flat(raw: dict, base: dict) -> dict:
    """``raw`` over ``base`` the long way: every section key by key, backbone_args whole."""
    out = copy.deepcopy(base)
    for k, v in raw.items():
        if isinstance(v, dict) and k != "backbone_args":
            out.setdefault(k, {})
            out[k] = _flat(v, out[k])
        else:
            out[k] = v
    return out


def test_every_bundled_config_equals_its_chain_written_out(tmp_path):
    """Each bundled config, its `base` chain resolved by hand into one file without `base`, loads
    to the same dict."""
    for name in bundled_names():
        chain, n = [], name
        while n:
            raw = yaml.safe_load((CONFIG_DIR / f"{n}.yaml").read_text())
            chain.append(raw)
            n = raw.pop("base", None)
        flat: dict = {}
        for raw in reversed(chain):
            flat = _flat(raw, flat)
        (tmp_path / f"{name}_flat.yaml").write_text(yaml.safe_dump(flat))
        assert load_config(tmp_path / f"{name}_flat.yaml") == load_config(name), name


def test_base_beside_the_file_then_bundled_and_backbone_args_replaced(tmp_path):
    (tmp_path / "mine.yaml").write_text("base: grasp\nname: mine\ntrain: {epochs: 3}\n")
    (tmp_path / "child.yaml").write_text(
        "base: mine\nname: child\nmodel: {backbone: pointnet2, backbone_args: {widths: [8, 16]}}\n")
    c = load_config(tmp_path / "child.yaml")
    g = load_config("grasp")
    assert c["name"] == "child" and c["train"]["epochs"] == 3 and c["train"]["lr"] == g["train"]["lr"]
    assert c["model"]["backbone_args"] == {"widths": [8, 16]}  # not merged with kpconv's keys
    assert c["model"]["hidden"] == g["model"]["hidden"]


def test_base_errors_name_the_file(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b\n")
    (tmp_path / "b.yaml").write_text("base: a\n")
    with pytest.raises(ConfigError, match=r"b.yaml: base 'a' leads back to itself \(a.yaml -> b.yaml -> a.yaml\)"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("base: nowhere\n")
    with pytest.raises(ConfigError, match=r"c.yaml: base 'nowhere': .*no bundled config of that name"):
        load_config(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("base: grasp\ntrain: {learning_rate: 1}\n")
    with pytest.raises(ConfigError, match="unknown key 'learning_rate'"):
        load_config(tmp_path / "d.yaml")
    (tmp_path / "e.yaml").write_text("base: [grasp]\n")
    with pytest.raises(ConfigError, match="base must be a config name"):
        load_config(tmp_path / "e.yaml")


def test_the_gpu_fine_tune_config_of_bench_loads(tmp_path):
    """bench/gpu_train_call.sh writes its fine-tune config as a heredoc on a bundled base: the
    text, with its folder filled in, must load to that base plus the four changes."""
    from pathlib import Path

    script = (Path(__file__).resolve().parent.parent / "bench" / "gpu_train_call.sh").read_text()
    body = script.split('cat > "$W/distil.yaml" <<CFG\n', 1)[1].split("\nCFG\n", 1)[0]
    (tmp_path / "distil.yaml").write_text(body.replace("$W", str(tmp_path)) + "\n")
    got = load_config(tmp_path / "distil.yaml")
    want = load_config("grasp_cpu_distil3")
    want["data"]["samples_per_epoch"], want["train"]["batch_size"] = 1024, 32
    want["train"]["init"] = "toolkit/models/weights/grasp.safetensors"
    want["train"]["functional_grasps"] = f"{tmp_path}/bank"
    want["loss"]["score_target"] = "attraction"
    assert got == want
