"""Checkpoints carry their config: a checkpoint alone rebuilds its model (training resume,
evaluation, the ROS nodes)."""

from __future__ import annotations

from pathlib import Path

import torch

from .config import ExperimentConfig, config_from_dict
from .errors import CheckpointError, ConfigError

FORMAT = "v2vlc-checkpoint-1"


def write_checkpoint(path: str | Path, state: dict) -> None:
    """Write a checkpoint dict atomically: to ``<path>.tmp`` next to it, then renamed over ``path``,
    so a reader or a crash never sees a half-written file. ``config_obj`` (what
    :func:`read_checkpoint` adds) is left out: a file holds only plain data. Every checkpoint write
    goes through here."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({k: v for k, v in state.items() if k != "config_obj"}, tmp)
    tmp.replace(path)


def save_checkpoint(path: str | Path, model: torch.nn.Module, cfg: ExperimentConfig, **extra) -> None:
    """Write model weights + config (+ optimiser state, history, ... in `extra`) atomically."""
    write_checkpoint(path, {"format": FORMAT, "config": cfg.to_dict(), "model": model.state_dict(), **extra})


def read_checkpoint(path: str | Path) -> dict:
    """The raw checkpoint dict, validated (format tag and config)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many types for corrupt files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a v2vlc checkpoint (missing format tag {FORMAT!r})")
    try:
        state["config_obj"] = config_from_dict(state["config"], where=f"{path}: config")
    except (KeyError, ConfigError) as err:
        raise CheckpointError(f"{path}: stored config is invalid: {err}") from err
    return state


def load_model(path: str | Path, device: str = "cpu"):
    """(model in eval mode, config, raw checkpoint dict) from a checkpoint file."""
    from .models.detector import CooperativeDetector

    state = read_checkpoint(path)
    cfg: ExperimentConfig = state["config_obj"]
    model = CooperativeDetector(cfg)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not match the stored config: {err}") from err
    return model.to(device).eval(), cfg, state
