"""The fusion registry: fusion modules by their config name (``fusion.method``).

Names: "none", "avefuse", "fcooper", "attfuse", "v2vnet" (``models.fusion.baselines``),
"v2vam" (``models.fusion.v2vam.V2VAM``, options intra / inter / uncertainty / passes / ...),
"cobevt" (``models.fusion.cobevt.CoBEVT``, fused axial attention) and "v2xvit"
(``models.fusion.v2xvit.V2XViT``, HMSA + MSwin).
This module imports both sides, so neither imports the other.
"""

from __future__ import annotations

import inspect

from torch import nn

from ...config import ExperimentConfig
from ...errors import ConfigError
from .baselines import AttFuse, AveFuse, FCooper, NoFusion, V2VNet
from .cobevt import CoBEVT
from .v2vam import V2VAM
from .v2xvit import V2XViT

_REGISTRY: dict[str, type[nn.Module]] = {
    "none": NoFusion,
    "avefuse": AveFuse,
    "fcooper": FCooper,
    "attfuse": AttFuse,
    "v2vnet": V2VNet,
    "v2vam": V2VAM,
    "cobevt": CoBEVT,
    "v2xvit": V2XViT,
}


def fusion_names() -> list[str]:
    """Names accepted by ``build_fusion``."""
    return list(_REGISTRY)


def build_fusion(name: str, channels: int, **options) -> nn.Module:
    """Build the fusion module ``name`` for ``channels``-channel features with ``options``
    (keyword arguments of its class). Raises ConfigError for an unknown name or option."""
    key = str(name).lower()
    if key not in _REGISTRY:
        raise ConfigError(f"fusion.method: unknown fusion {name!r}; expected one of {fusion_names()}")
    cls = _REGISTRY[key]
    params = inspect.signature(cls.__init__).parameters
    allowed = [p for p in params if p not in ("self", "channels")]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"fusion: option(s) {unknown} not accepted by {key!r}; accepted: {allowed}")
    return cls(channels, **options)


def fusion_options(cfg: ExperimentConfig) -> dict:
    """Constructor options of the fusion module of ``cfg``: V2VAM takes the branch / uncertainty /
    passes switches, CoBEVT and V2X-ViT their transformer sizes (CoBEVT also ``data.max_cav``,
    the extent of its agent-offset bias); the other baselines take none (``build_fusion`` rejects
    unknown options)."""
    f = cfg.fusion
    if f.method == "cobevt":
        return {"window": f.window, "heads": f.heads, "depth": f.depth, "mlp_dim": f.mlp_dim,
                "dropout": f.dropout, "max_cav": cfg.data.max_cav}
    if f.method == "v2xvit":
        return {"windows": list(f.windows), "heads": f.heads, "depth": f.depth, "mlp_dim": f.mlp_dim,
                "dropout": f.dropout}
    if f.method != "v2vam":
        return {}
    return {"intra": f.intra, "inter": f.inter, "uncertainty": f.uncertainty, "passes": f.passes,
            "residual": f.residual, "inter_residual": f.inter_residual, "pool_kernel": f.pool_kernel,
            "out_norm": f.out_norm, "null_key": f.null_key, "clean_norm": f.clean_norm}
