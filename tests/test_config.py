"""Experiment configs: every packaged config loads; wrong keys/types/values get clear errors."""

import pytest
import yaml

from v2vlc_core.config import CONFIG_DIR, config_from_dict, load_config
from v2vlc_core.errors import ConfigError


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_packaged_config_loads(path):
    cfg = load_config(path)
    assert cfg.name == path.stem
    c, h, w = cfg.feature_shape
    assert c == cfg.backbone.shrink_channels and h * cfg.backbone.feature_stride == cfg.pillars.grid_size[0]


def test_paper_and_cpu_scale_shapes():
    assert load_config("paper_v2vam_lcrn").feature_shape == (256, 50, 176)
    assert load_config("paper_v2vam_lcrn").pillars.grid_size == (200, 704)
    cpu = load_config("cpu_v2vam_lcrn")
    assert cpu.fusion.method == "v2vam" and cpu.lcrn.enabled and cpu.fusion.uncertainty


def test_paper_and_cpu_families_differ_only_in_numbers():
    paper, cpu = load_config("paper_v2vam_lcrn").to_dict(), load_config("cpu_v2vam_lcrn").to_dict()

    def kinds(d):
        return {k: (kinds(v) if isinstance(v, dict) else type(v).__name__) for k, v in d.items()
                if k not in ("name", "description")}

    assert kinds(paper) == kinds(cpu)
    # switches are equal; F's pooling window is a size in cells, scaled with the grid
    for section in ("fusion", "channel"):
        assert {k: v for k, v in paper[section].items() if k != "pool_kernel"} == {
            k: v for k, v in cpu[section].items() if k != "pool_kernel"}


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def test_base_inheritance_overrides_only_given_keys(tmp_path):
    base = _write(tmp_path, "base.yaml", {"name": "b", "train": {"epochs": 3, "lr": 0.01}})
    child = _write(tmp_path, "child.yaml", {"base": base.name, "name": "c", "train": {"epochs": 5}})
    cfg = load_config(child)
    assert (cfg.name, cfg.train.epochs, cfg.train.lr) == ("c", 5, 0.01)


@pytest.mark.parametrize("data, message", [
    ({"trian": {}}, "unknown key(s) ['trian']"),
    ({"train": {"epochs": "ten"}}, "train.epochs: expected an integer"),
    ({"train": {"epochs": 0}}, "epochs/batch_size: must be >= 1"),
    ({"fusion": {"method": "transformer"}}, "fusion.method: must be one of"),
    ({"pillars": {"voxel_size": [0.3, 0.4, 4]}}, "whole number of voxels"),
    ({"lcrn": {"kernel_size": 4}}, "kernel_size: must be odd"),
    ({"channel": {"value_range": [5, 1]}}, "value_range"),
    ({"fusion": {"method": "v2vam", "uncertainty": True}, "lcrn": {"enabled": False}}, "needs lcrn.enabled"),
    ({"head": {"pos_iou": 0.3, "neg_iou": 0.45}}, "need 0 < neg <= pos < 1"),
])
def test_bad_configs_name_the_key(data, message):
    with pytest.raises(ConfigError) as err:
        config_from_dict(data, where="exp.yaml")
    assert message in str(err.value) and "exp.yaml" in str(err.value)


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    loop = _write(tmp_path, "loop.yaml", {"base": "loop.yaml"})
    with pytest.raises(ConfigError, match="circular"):
        load_config(loop)


def test_roundtrip_through_dict():
    cfg = load_config("cpu_v2vam_lcrn")
    assert config_from_dict(cfg.to_dict()) == cfg


def test_scene_tools_use_the_cpu_config_eval_range():
    from v2vlc_core.scenes.stats import CPU_EVAL_RANGE

    assert list(CPU_EVAL_RANGE) == load_config("cpu_base").data.eval_range
