"""Experiment configuration: one YAML file per experiment, validated on load.

A config file may name a `base:` file (relative to itself) whose values it overrides, so each
experiment file lists only what differs from its family (e.g. the CPU-scale or the paper-scale
base). Unknown keys, wrong types and out-of-range values raise `ConfigError` naming the file
and the dotted key.
"""

from __future__ import annotations

import copy
import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .channel.spec import (
    DEFAULT_MTU,
    FEATURE_MODES,
    HEADER_SIZE,
    IDEAL_UNITS,
    LOSSY,
    LOSSY_REPEAT,
    MIXED,
    MTU_MAX,
    PACKET,
    ChannelConfigError,
    check_value_range,
    parse_train_channel,
)
from .errors import ConfigError

CONFIG_DIR = Path(__file__).parent / "configs"

# the names models.fusion.registry builds (checked by tests/test_models_fusion.py); config
# validation must not import torch
FUSION_METHODS = ("none", "avefuse", "fcooper", "attfuse", "v2vnet", "v2vam", "cobevt", "v2xvit")
LCRN_DESIGNS = ("kernel", "element")


@dataclass
class DataConfig:
    """Which vehicles form a cooperative sample and where ground truth is counted."""

    max_cav: int = 5  # ego included
    comm_range: float = 70.0  # metres, 2-D distance between LiDAR poses
    eval_range: list[float] = field(default_factory=lambda: [-140.0, -40.0, 140.0, 40.0])
    # x_min, y_min, x_max, y_max (ego frame); GT boxes fully inside are evaluated.

    def validate(self, where):
        _check(self.max_cav >= 1, where, "max_cav", "must be >= 1")
        _check(self.comm_range > 0, where, "comm_range", "must be > 0")
        _check(len(self.eval_range) == 4 and self.eval_range[0] < self.eval_range[2]
               and self.eval_range[1] < self.eval_range[3], where, "eval_range",
               "must be [x_min, y_min, x_max, y_max] with min < max")


@dataclass
class PillarConfig:
    """Pillarisation grid (PointPillars)."""

    lidar_range: list[float] = field(default_factory=lambda: [-140.8, -40.0, -3.0, 140.8, 40.0, 1.0])
    voxel_size: list[float] = field(default_factory=lambda: [0.4, 0.4, 4.0])
    max_points_per_pillar: int = 32
    max_pillars_train: int = 32000
    max_pillars_test: int = 70000

    @property
    def grid_size(self) -> tuple[int, int]:
        """(H, W) of the pillar grid: y -> rows, x -> columns."""
        r, v = self.lidar_range, self.voxel_size
        return round((r[4] - r[1]) / v[1]), round((r[3] - r[0]) / v[0])

    def validate(self, where):
        r, v = self.lidar_range, self.voxel_size
        _check(len(r) == 6 and r[0] < r[3] and r[1] < r[4] and r[2] < r[5], where, "lidar_range",
               "must be [x_min, y_min, z_min, x_max, y_max, z_max] with min < max")
        _check(len(v) == 3 and all(x > 0 for x in v), where, "voxel_size", "must be 3 positive numbers")
        for i, name in ((0, "x"), (1, "y")):
            cells = (r[i + 3] - r[i]) / v[i]
            _check(abs(cells - round(cells)) < 1e-6, where, "voxel_size",
                   f"the {name} extent of lidar_range must be a whole number of voxels")
        _check(self.max_points_per_pillar >= 1, where, "max_points_per_pillar", "must be >= 1")
        _check(self.max_pillars_train >= 1 and self.max_pillars_test >= 1, where, "max_pillars_*",
               "must be >= 1")


@dataclass
class BackboneConfig:
    """PillarVFE + 2-D backbone + shrink header (whose output is the shared tensor)."""

    vfe_filters: int = 64
    layer_nums: list[int] = field(default_factory=lambda: [3, 5, 8])
    layer_strides: list[int] = field(default_factory=lambda: [2, 2, 2])
    num_filters: list[int] = field(default_factory=lambda: [64, 128, 256])
    upsample_strides: list[int] = field(default_factory=lambda: [1, 2, 4])
    num_upsample_filters: list[int] = field(default_factory=lambda: [128, 128, 128])
    shrink_channels: int = 256
    shrink_stride: int = 2

    def validate(self, where):
        n = len(self.layer_nums)
        for key in ("layer_strides", "num_filters", "upsample_strides", "num_upsample_filters"):
            _check(len(getattr(self, key)) == n, where, key, f"must have {n} entries like layer_nums")
        total = 1
        for i, s in enumerate(self.layer_strides):
            total *= s
            _check(total == self.upsample_strides[i] * self.layer_strides[0], where, "upsample_strides",
                   "each upsampled block must return to the first block's stride")
        _check(self.shrink_channels >= 1 and self.shrink_stride >= 1, where, "shrink_*", "must be >= 1")

    @property
    def feature_stride(self) -> int:
        """Stride of the shared tensor with respect to the pillar grid."""
        return self.layer_strides[0] * self.shrink_stride


@dataclass
class FusionConfig:
    """How the ego fuses its own feature with the (repaired) CAV features."""

    method: str = "none"
    intra: bool = True  # V2VAM: intra-vehicle attention branch
    inter: bool = True  # V2VAM: inter-vehicle attention branch
    uncertainty: bool = False  # V2VAM: LCRN's repair uncertainty down-weights inter-attention logits
    passes: int = 2  # consecutive criss-cross attention passes
    residual: bool = True  # V2VAM: CCNet form kv + gamma * attention per pass (gamma from 0)
    # V2VAM's inter branch: keep that pass-through of the CAV feature (gated by LCRN's uncertainty
    # when given); false: the paper's bare A_inter = CC(H_e, CC(H_e, H_s)), intra keeps its residual
    inter_residual: bool = True
    pool_kernel: int = 3  # V2VAM's F: window of its stride-1 max and average pooling (cells)
    out_norm: bool = True  # V2VAM's F: BatchNorm between its conv and ReLU
    # V2VAM's inter branch with uncertainty: one extra "null" key with a zero value in every
    # softmax, so keys that are all uncertain hand their weight to nothing instead of to each
    # other (the bias -s log b alone only re-weights keys RELATIVE to each other)
    null_key: bool = False
    # false: the model never sees a CAV (each sample reduced to its ego before the channel; the
    # cooperative ground truth unchanged) - the capacity-matched ego-only control of a fusion model
    cavs: bool = True
    # element-aware LCRN only: a CAV whose predicted intact share (mean over its feature) is below
    # this is not fused at all - the sample falls back to the ego alone (0: every CAV is fused)
    min_intact_share: float = 0.0
    # V2VAM with the element-aware LCRN: F's batch norm keeps a second set of running statistics,
    # calibrated after training on clean frames (train.clean_norm_frames), for the frames whose
    # every CAV the repair finds intact - a predicted intact share of at least clean_norm_share
    # (clean features score 0.97-0.996 on the twin test split, 2 % Lossy noise 0.95-0.98, 5 %
    # 0.92-0.96). Why: models/fusion/state_norm.py
    clean_norm: bool = False
    clean_norm_share: float = 0.95
    # CoBEVT / V2X-ViT (the transformer baselines; defaults: the sizes the paper ran them with, at 256
    # channels: its CoBEVT and V2X-ViT configurations)
    window: int = 4  # CoBEVT: side of its local windows and of its sparse grid (cells)
    windows: list[int] = field(default_factory=lambda: [4, 8, 16])  # V2X-ViT: MSwin window sides, ascending
    heads: int = 8  # attention heads (V2X-ViT: of HMSA and of the middle MSwin window)
    depth: int = 3  # FAX blocks / V2X-ViT layers
    mlp_dim: int = 256  # hidden width of their token MLPs
    dropout: float = 0.0  # their dropout rate (attention outputs, MLPs)

    def validate(self, where):
        _check(self.method in FUSION_METHODS, where, "method", f"must be one of {FUSION_METHODS}")
        _check(self.passes >= 1, where, "passes", "must be >= 1")
        _check(self.pool_kernel >= 1 and self.pool_kernel % 2 == 1, where, "pool_kernel",
               "must be a positive odd integer")
        _check(self.method != "v2vam" or self.intra or self.inter, where, "intra/inter",
               "V2VAM needs at least one of its two branches")
        _check(0.0 <= self.min_intact_share < 1.0, where, "min_intact_share", "must be in [0, 1)")
        _check(0.0 < self.clean_norm_share <= 1.0, where, "clean_norm_share", "must be in (0, 1]")
        _check(not self.clean_norm or (self.method == "v2vam" and self.out_norm), where, "clean_norm",
               "needs fusion.method: v2vam with out_norm: true (the batch norm whose statistics it splits)")
        _check(self.window >= 1, where, "window", "must be >= 1")
        _check(len(self.windows) >= 1 and all(w >= 1 for w in self.windows)
               and all(a < b for a, b in zip(self.windows, self.windows[1:])), where, "windows",
               "must be one or more positive window sides, strictly ascending")
        for key in ("heads", "depth", "mlp_dim"):
            _check(getattr(self, key) >= 1, where, key, "must be >= 1")
        _check(0.0 <= self.dropout < 1.0, where, "dropout", "must be in [0, 1)")


@dataclass
class LCRNConfig:
    """The LC-aware Repair Network applied to every received CAV feature."""

    enabled: bool = False
    kernel_size: int = 5
    base_channels: int = 64
    uncertainty: bool = True  # also predict a per-location repair uncertainty (log scale)
    # "kernel": the paper's LCRN (one k x k kernel per location, shared by all channels);
    # "element": ours - a per-element lost/kept prediction, kept elements pass, lost ones are
    # filled from kept neighbours (models/lcrn.py)
    design: str = "kernel"
    # the element-aware LCRN also takes the receiver's KNOWN erasures (the packet channel's missing
    # ranges, decoded to elements): they are lost for sure (kept = 0), whatever the values say;
    # under Lossy the receiver knows none, so nothing changes there
    known_erasures: bool = False

    def validate(self, where):
        _check(self.kernel_size >= 1 and self.kernel_size % 2 == 1, where, "kernel_size", "must be odd")
        _check(self.base_channels >= 1, where, "base_channels", "must be >= 1")
        _check(self.design in LCRN_DESIGNS, where, "design", f"must be one of {LCRN_DESIGNS}")
        _check(not self.known_erasures or self.design == "element", where, "known_erasures",
               "needs design: element (the kernel LCRN has no per-element kept mask)")


@dataclass
class HeadConfig:
    """Anchor head: anchors, target assignment."""

    anchor_size: list[float] = field(default_factory=lambda: [3.9, 1.6, 1.56])  # l, w, h
    anchor_yaws_deg: list[float] = field(default_factory=lambda: [0.0, 90.0])
    anchor_z: float = -1.0
    pos_iou: float = 0.6
    neg_iou: float = 0.45

    def validate(self, where):
        _check(len(self.anchor_size) == 3 and all(x > 0 for x in self.anchor_size), where,
               "anchor_size", "must be [l, w, h], positive")
        _check(len(self.anchor_yaws_deg) >= 1, where, "anchor_yaws_deg", "needs at least one yaw")
        _check(0 < self.neg_iou <= self.pos_iou < 1, where, "pos_iou/neg_iou", "need 0 < neg <= pos < 1")


@dataclass
class LossConfig:
    """Detection and repair loss weights (paper: 1.0 * L_det + 0.1 * L_LC)."""

    cls_weight: float = 1.0
    reg_weight: float = 2.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    smooth_l1_beta: float = 1.0 / 9.0
    det_weight: float = 1.0
    repair_weight: float = 0.1
    # element-aware LCRN only: weight of the binary cross-entropy of its per-element lost/kept
    # prediction against the channel's true mask (known in training)
    mask_weight: float = 1.0

    def validate(self, where):
        for key in ("cls_weight", "reg_weight", "det_weight", "repair_weight", "mask_weight"):
            _check(getattr(self, key) >= 0, where, key, "must be >= 0")
        _check(0 < self.focal_alpha < 1, where, "focal_alpha", "must be in (0, 1)")
        _check(self.smooth_l1_beta > 0, where, "smooth_l1_beta", "must be > 0")


@dataclass
class ChannelConfig:
    """The lossy channel used in Scheme II training (and by default in lossy evaluation)."""

    # the channel Scheme II trains with: spec.FEATURE_MODES, "packet", "mixed" or "lossy_repeat"
    # (the reference code's repeating draw, a probe)
    train_mode: str = LOSSY
    value_range: typing.Any = "auto"  # "auto" (each transmitted feature's own min/max) or [lo, hi]
    # Scheme II curriculum: the share of training CAV features that arrive intact (p = 0); the
    # rest draw p ~ U[0,1] (0: the paper's U[0,1]). Evaluation never uses it.
    train_ideal_share: float = 0.0
    # what one intact draw covers: "cav" (each CAV feature on its own) or "frame" (every CAV of the
    # frame together; with "cav" a frame of 4 CAVs is all intact only 0.25^4 of the time, while the
    # ideal channel at test time sends every CAV intact)
    train_ideal_unit: str = "cav"
    # train_mode "packet": the link's packet channel, fragment loss per ~ U[0, train_per_max] per
    # CAV feature, fragments of `mtu` bytes
    train_per_max: float = 0.6
    mtu: int = DEFAULT_MTU
    # train_mode "mixed": the share of CAV features that take the packet channel (as above); the
    # rest take Lossy with p ~ U[0,1]
    train_packet_share: float = 0.5
    # `v2vlc train --channel`: the training channel in the --channel syntax (e.g. "lossy:p=0.3",
    # "packet:per=0.1,mtu=1200"; channel.spec.parse_train_channel); "" = the scheme's channel
    train_channel: str = ""

    def validate(self, where):
        modes = (*FEATURE_MODES, LOSSY_REPEAT, PACKET, MIXED)
        _check(self.train_mode in modes, where, "train_mode", f"must be one of {modes}")
        _check(0.0 < self.train_per_max <= 1.0, where, "train_per_max", "must be in (0, 1]")
        _check(0.0 < self.train_packet_share < 1.0, where, "train_packet_share", "must be in (0, 1)")
        _check(HEADER_SIZE < self.mtu <= MTU_MAX, where, "mtu", f"must be in ({HEADER_SIZE}, {MTU_MAX}]")
        _check(0.0 <= self.train_ideal_share < 1.0, where, "train_ideal_share", "must be in [0, 1)")
        _check(self.train_ideal_unit in IDEAL_UNITS, where, "train_ideal_unit", f"must be one of {IDEAL_UNITS}")
        if self.train_channel:
            try:
                parse_train_channel(self.train_channel, f"{where}.train_channel")
            except ChannelConfigError as err:
                raise ConfigError(str(err)) from err
        # YAML gives the pair as a list; the range rule itself is the schema's
        try:
            ok = isinstance(self.value_range, str | list) and bool(check_value_range(self.value_range))
        except ChannelConfigError:
            ok = False
        _check(ok, where, "value_range", 'must be "auto" or [lo, hi], finite, with lo < hi')


LR_SCHEDULES = ("step", "cosine")


@dataclass
class TrainConfig:
    """Optimisation (paper: Adam, lr 1e-3, x0.1 every 10 epochs)."""

    epochs: int = 30
    batch_size: int = 2
    lr: float = 1e-3
    weight_decay: float = 1e-4
    lr_step_epochs: int = 10
    lr_gamma: float = 0.1
    grad_clip: float = 10.0
    seed: int = 0
    val_every_epochs: int = 1
    val_max_frames: int = 0  # 0: the whole validation split
    num_workers: int = 0
    # a checkpoint whose weights start this run (every tensor whose name and shape match; the
    # rest keeps its seeded init), e.g. a Scheme I model fine-tuned under loss; "" = none
    init_from: str = ""
    # keep the encoder (pillar VFE, backbone, shrink header) of init_from fixed: its shared
    # features are computed once per training frame and only repair, fusion and head train
    # (the study's shared pretrained encoder; the paper trains end to end: false)
    freeze_encoder: bool = False
    # with freeze_encoder: a folder where the encoded training split is kept (keyed by encoder,
    # pillars, seed and frames), so the runs sharing one frozen encoder encode it once; "" = none
    feature_cache: str = ""
    # the only parameters that train: full names, dotted prefixes or shell patterns, e.g. [lcrn,
    # "fusion.inter_att.blocks.*.null_logit"]; [] = all that a frozen encoder leaves. A batch norm
    # whose weights do not train keeps its running statistics
    trainable: list[str] = field(default_factory=list)
    # learning-rate schedule per epoch: "step" (x lr_gamma every lr_step_epochs, the paper's) or
    # "cosine" (decay to lr_min_ratio * lr over the run after warmup_epochs of linear warm-up)
    schedule: str = "step"
    warmup_epochs: int = 0
    lr_min_ratio: float = 0.01
    # with fusion.clean_norm: the training frames (the first ones, on the ideal channel) whose
    # fused features give the clean statistics, computed after the last epoch
    clean_norm_frames: int = 200

    def validate(self, where):
        _check(self.epochs >= 1 and self.batch_size >= 1, where, "epochs/batch_size", "must be >= 1")
        _check(self.clean_norm_frames >= 1, where, "clean_norm_frames", "must be >= 1")
        _check(self.schedule in LR_SCHEDULES, where, "schedule", f"must be one of {list(LR_SCHEDULES)}, "
               f"got {self.schedule!r}")
        _check(self.warmup_epochs >= 0 and 0 <= self.lr_min_ratio <= 1, where, "warmup_epochs/lr_min_ratio",
               "warmup_epochs >= 0, 0 <= lr_min_ratio <= 1")
        _check(isinstance(self.trainable, list) and all(isinstance(n, str) and n for n in self.trainable),
               where, "trainable", f"must be a list of parameter names, prefixes or patterns, got {self.trainable!r}")
        _check(not self.trainable or self.init_from, where, "trainable",
               "needs train.init_from (the checkpoint whose other weights stay fixed)")
        _check(not self.freeze_encoder or self.init_from, where, "freeze_encoder",
               "needs train.init_from (the checkpoint whose encoder stays fixed)")
        _check(self.lr > 0 and self.lr_step_epochs >= 1 and 0 < self.lr_gamma <= 1, where,
               "lr/lr_step_epochs/lr_gamma", "lr > 0, lr_step_epochs >= 1, 0 < lr_gamma <= 1")
        _check(self.num_workers >= 0 and self.val_every_epochs >= 1, where, "num_workers/val_every_epochs",
               "num_workers >= 0, val_every_epochs >= 1")


@dataclass
class PostprocessConfig:
    """Decoding: score threshold, rotated BEV NMS."""

    score_threshold: float = 0.2
    nms_iou: float = 0.15
    max_boxes: int = 100

    def validate(self, where):
        _check(0 <= self.score_threshold < 1, where, "score_threshold", "must be in [0, 1)")
        _check(0 < self.nms_iou <= 1, where, "nms_iou", "must be in (0, 1]")
        _check(self.max_boxes >= 1, where, "max_boxes", "must be >= 1")


@dataclass
class ExperimentConfig:
    """One experiment: data protocol, model, losses, channel, optimisation, decoding."""

    name: str = "unnamed"
    description: str = ""
    data: DataConfig = field(default_factory=DataConfig)
    pillars: PillarConfig = field(default_factory=PillarConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    lcrn: LCRNConfig = field(default_factory=LCRNConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)

    def validate(self, where="config"):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if hasattr(value, "validate"):
                value.validate(f"{where}: {f.name}")
        # both read the element-aware LCRN's uncertainty as the predicted intact share
        for key, used in (("min_intact_share", self.fusion.min_intact_share > 0),
                          ("clean_norm", self.fusion.clean_norm)):
            _check(not used or (self.lcrn.enabled and self.lcrn.design == "element" and self.lcrn.uncertainty),
                   f"{where}: fusion", key, "needs the element-aware LCRN (lcrn.design: element, "
                   "lcrn.uncertainty: true), whose uncertainty is the intact share")
        if self.fusion.method == "v2vam" and self.fusion.uncertainty:
            _check(self.lcrn.enabled and self.lcrn.uncertainty, f"{where}: fusion", "uncertainty",
                   "uncertainty-aware V2VAM needs lcrn.enabled and lcrn.uncertainty (the uncertainty "
                   "comes from the repair network); set fusion.uncertainty: false otherwise")
        h, w = self.pillars.grid_size
        s = self.backbone.feature_stride
        _check(h % s == 0 and w % s == 0, f"{where}: pillars", "lidar_range",
               f"grid {h}x{w} must be divisible by the feature stride {s}")
        return self

    @property
    def feature_shape(self) -> tuple[int, int, int]:
        """(C, H, W) of the shared tensor."""
        h, w = self.pillars.grid_size
        s = self.backbone.feature_stride
        return self.backbone.shrink_channels, h // s, w // s

    def to_dict(self) -> dict:
        """Plain-data form (what checkpoints store)."""
        return dataclasses.asdict(self)


def _check(condition, where, key, message):
    if not condition:
        raise ConfigError(f"{where}.{key}: {message}")


def _deep_merge(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _build(cls, data, where):
    """Build dataclass `cls` from a dict, rejecting unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(names)}")
    kwargs = {}
    for key, value in data.items():
        kwargs[key] = _coerce(hints[key], value, f"{where}.{key}")
    return cls(**kwargs)


def _coerce(hint, value, where):
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, where)
    if hint is typing.Any:
        return value
    if origin is list:
        (item,) = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return [_coerce(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported type {hint}")


def resolve_config_path(name_or_path: str | Path) -> Path:
    """A config given by path, or by name of a file in the packaged `configs/` folder."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    for candidate in (CONFIG_DIR / p, CONFIG_DIR / f"{p}.yaml"):
        if candidate.is_file():
            return candidate
    known = sorted(q.stem for q in CONFIG_DIR.glob("*.yaml"))
    raise ConfigError(f"config {name_or_path!s} not found (a path, or one of {known})")


def _load_raw(path: Path, seen: tuple = ()) -> dict:
    if path in seen:
        raise ConfigError(f"{path}: circular 'base:' chain {[str(s) for s in seen]}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from err
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err}") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    base = data.pop("base", None)
    if base is not None:
        data = _deep_merge(_load_raw((path.parent / base).resolve(), seen + (path,)), data)
    return data


def load_config(name_or_path: str | Path) -> ExperimentConfig:
    """Load and validate an experiment config (a path or a packaged config name)."""
    path = resolve_config_path(name_or_path).resolve()
    return config_from_dict(_load_raw(path), where=str(path))


def config_from_dict(data: dict, where: str = "config") -> ExperimentConfig:
    """Validate a plain dict (e.g. the copy stored in a checkpoint) into an ExperimentConfig."""
    return _build(ExperimentConfig, data, where).validate(where)


def parse_set_options(items: list[str]) -> dict:
    """``["train.seed=1", "fusion.null_key=true"]`` (``--set`` options) -> nested overrides for
    :func:`with_overrides`; each value is read as YAML (numbers, booleans, lists)."""
    flat: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name or "." in name:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. train.schedule=cosine")
        try:
            flat[key.strip()] = yaml.safe_load(value) if value.strip() else ""
        except yaml.YAMLError as err:
            raise ConfigError(f"--set {item!r}: the value is not valid YAML: {err}") from err
    return nested_overrides(flat)


def nested_overrides(flat: dict) -> dict:
    """``{"train.seed": 1}`` ("SECTION.KEY" -> value, as ``--set`` and the study's records give
    them) -> ``{"train": {"seed": 1}}`` for :func:`with_overrides`."""
    out: dict = {}
    for key, value in flat.items():
        section, _, name = key.partition(".")
        out.setdefault(section, {})[name] = value
    return out


def with_overrides(cfg: ExperimentConfig, overrides: dict, where: str = "overrides") -> ExperimentConfig:
    """``cfg`` with some values replaced (nested by section, e.g. ``{"train": {"seed": 1}}``),
    validated again like a loaded file; ``cfg`` itself is not changed."""
    return config_from_dict(_deep_merge(cfg.to_dict(), overrides), where=f"{cfg.name} with {where}")
