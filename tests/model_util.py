"""Helpers for the model tests: a tiny version of a shipped config (8-channel backbone, 4-channel
repair) that builds and runs in milliseconds."""

from v2vlc_core.config import config_from_dict, load_config
from v2vlc_core.models.detector import seeded_detector


def tiny_config(name: str = "cpu_v2vam_lcrn", **fusion):
    """``name``'s config with a tiny backbone and repair network, no init_from; ``fusion`` keys
    override the fusion section."""
    raw = load_config(name).to_dict()
    raw["train"]["init_from"] = ""
    for key in ("num_filters", "num_upsample_filters"):
        raw["backbone"][key] = [8, 8, 8]
    raw["backbone"].update(vfe_filters=8, shrink_channels=8)
    raw["lcrn"]["base_channels"] = 4
    raw["fusion"].update(fusion)
    return config_from_dict(raw, where="test")


def tiny_model(name: str, **fusion):
    """(eval-mode detector seeded with 0, its config) of :func:`tiny_config`."""
    cfg = tiny_config(name, **fusion)
    return seeded_detector(cfg, 0).eval(), cfg
