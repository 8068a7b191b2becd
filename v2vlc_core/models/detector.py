"""CooperativeDetector: PointPillars encoder -> (the caller's channel) -> repair -> fusion -> anchor head.

The model is grouped by stage of the data flow (docs/ARCHITECTURE.md); this module assembles it:

1. ``encode`` (``models.encoder``): PillarVFE -> scatter -> BEV backbone -> shrink header = the
   SHARED feature (A, C, H, W) of every agent (all CAV points were projected into the ego frame
   before pillarisation, so every map lies on the ego grid).
2. The channel between the vehicles is not part of the model: ``forward`` / ``forward_features``
   take it as an argument (``channel``, a callable on the clean features; offline it is
   ``v2vlc_core.channel.offline.channel_step``, which corrupts the non-ego agents only). The clean
   features are kept as the repair target.
3. ``fuse``: the repair network (``models.repair``) repairs every non-ego feature when
   ``cfg.lcrn.enabled``; then the fusion module (``models.fusion.registry.build_fusion``) merges
   each sample's agents into the ego's (B, C, H, W). With ``fusion.uncertainty`` the LCRN
   log-scale maps go to the fusion as ``uncertainty``.
4. ``head`` (``models.head``): 1x1 convs -> class logits (B, n_a, H, W), box codes (B, 7 n_a, H, W);
   ``decode``: boxes + rotated-BEV NMS (``models.head.decode``).

Loss (:meth:`loss`): ``det_weight * (cls_weight * focal + reg_weight * smooth-L1)`` plus, when
LCRN is on and the batch has CAVs, ``repair_weight * L_repair`` with
``L_repair = L1(repaired, clean)`` (the paper's L_LC) and, when ``lcrn.uncertainty``, plus the
Laplace NLL of the DETACHED residual ``|repaired.detach() - clean|`` w.r.t. the predicted
log-scale. Detaching keeps the paper's L1 as the only repair objective for the repaired
feature (the NLL's 1/b weighting would otherwise re-weight the repair towards easy locations);
the NLL only trains the scale head to predict the expected absolute repair error. The clean
feature is a target and is detached too: the encoder is trained by the detection loss only
(the repair loss must not be able to shrink the features to make repair easier).

With the element-aware LCRN (``lcrn.design: element``, ours) the repair part is the paper's L1
plus ``mask_weight`` times the mean BCE of every detection stage's lost/kept logits against the
channel's true mask (``out["lost_mask"]``, from the channel step; without one nothing was lost;
part ``mask``); ``fusion.min_intact_share`` leaves out the CAVs it judges almost entirely lost
(``usable_cavs``), and ``fusion.cavs: false`` reduces every sample to its ego before the channel
(the capacity-matched ego-only control).

A sample with ``record_len == 1`` is ego-only (No Fusion for that sample).
"""

from __future__ import annotations

import fnmatch
from collections.abc import Callable

import torch
from torch import nn

from ..config import ExperimentConfig
from ..errors import ConfigError
from .agents import ego_only_features, non_ego_mask, sample_index
from .encoder.backbone import BaseBEVBackbone, ShrinkHeader
from .encoder.pillars import PillarVFE, PointPillarScatter
from .fusion.registry import build_fusion, fusion_options
from .head.anchors import AnchorHead, flatten_outputs, make_anchors
from .head.decode import decode_predictions
from .head.loss import assign_targets, sigmoid_focal_loss, smooth_l1_box_loss
from .repair.lcrn import ElementLCRN, build_lcrn, lost_mask_bce, repair_l1_loss, repair_laplace_nll

# What a detector is handed between encode and fuse: (clean (A, C, H, W), record_len (B,)) ->
# {"received": (A, C, H, W), ...}; further entries (p_used, lost_mask) go to the output as they are.
ChannelStep = Callable[[torch.Tensor, torch.Tensor], dict]


def _names_parameter(name: str, parameter: str) -> bool:
    """``train.trainable``'s rule: a name is the parameter's full name, a dotted prefix of it or a
    shell pattern matching it."""
    return parameter == name or parameter.startswith(name + ".") or fnmatch.fnmatchcase(parameter, name)


class CooperativeDetector(nn.Module):
    """The whole cooperative detector of one experiment config (see the module docstring)."""

    def __init__(self, cfg: ExperimentConfig):
        super().__init__()
        self.cfg = cfg
        pc, bc = cfg.pillars, cfg.backbone
        self.vfe = PillarVFE(bc.vfe_filters, pc.lidar_range, pc.voxel_size)
        self.scatter = PointPillarScatter(pc.grid_size)
        self.backbone = BaseBEVBackbone(bc.vfe_filters, bc.layer_nums, bc.layer_strides, bc.num_filters,
                                        bc.upsample_strides, bc.num_upsample_filters)
        self.shrink = ShrinkHeader(self.backbone.out_channels, bc.shrink_channels, bc.shrink_stride)
        c, h, w = cfg.feature_shape
        self.channels = c
        self.lcrn = build_lcrn(cfg) if cfg.lcrn.enabled else None
        self.fusion = build_fusion(cfg.fusion.method, c, **fusion_options(cfg))
        n_a = len(cfg.head.anchor_yaws_deg)
        self.anchor_head = AnchorHead(c, n_a)
        anchors = make_anchors((h, w), pc.lidar_range, pc.voxel_size, bc.feature_stride,
                               cfg.head.anchor_size, cfg.head.anchor_yaws_deg, cfg.head.anchor_z)
        self.register_buffer("anchors", anchors.reshape(-1, 7), persistent=False)

    # ------------------------------------------------------------------ stages
    def encoder_modules(self) -> tuple[nn.Module, ...]:
        """The modules of step 1 (``encode``): what ``train.freeze_encoder`` keeps fixed."""
        return (self.vfe, self.scatter, self.backbone, self.shrink)

    def freeze_encoder(self) -> None:
        """Stop gradients into the encoder (its weights stay those it was initialised with)."""
        for module in self.encoder_modules():
            module.requires_grad_(False)

    def train_only(self, names) -> int:
        """Stop gradients into every parameter but those named: a name is a parameter's full name,
        a dotted prefix of it (``lcrn``) or a shell pattern (``fusion.inter_att.blocks.*.null_logit``);
        what a frozen encoder already fixed stays fixed. Returns how many parameter tensors still
        train; a name that matches no parameter raises ``ConfigError`` (``train.trainable``)."""
        names = list(names)
        params = dict(self.named_parameters())
        unmatched = [n for n in names if not any(_names_parameter(n, k) for k in params)]
        if unmatched:
            raise ConfigError(f"train.trainable: no parameter named {', '.join(map(repr, unmatched))} in "
                              f"{self.cfg.name} (top-level modules: {', '.join(sorted({k.split('.')[0] for k in params}))})")
        kept = 0
        for k, q in params.items():
            q.requires_grad_(q.requires_grad and any(_names_parameter(n, k) for n in names))
            kept += int(q.requires_grad)
        return kept

    def fixed_norms(self) -> list[nn.Module]:
        """The batch norms whose affine parameters do not train (a frozen encoder's, or those
        ``train.trainable`` leaves out): training keeps them in eval mode, so their running
        statistics stay those of the weights they belong to."""
        return [m for m in self.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)
                and m.weight is not None and not m.weight.requires_grad]

    def encode(self, voxels, num_points, coords, num_agents: int) -> torch.Tensor:
        """Pillars of all agents -> shared features (A, C, H, W); coords (P, 3) [agent, iy, ix]."""
        pf = self.vfe(voxels, num_points, coords)
        bev = self.scatter(pf, coords, int(num_agents))
        # the backbone runs in the scatter's channels_last layout; the shared feature leaves in the
        # standard one, so the channel's noise draws and the codec see the same layout everywhere
        return self.shrink(self.backbone(bev)).contiguous()

    def fuse(self, features: torch.Tensor, record_len: torch.Tensor, erased: torch.Tensor | None = None):
        """(A, C, H, W) received features -> (fused (B, C, H, W), aux). ``erased`` (A, C, H, W)
        bool: the elements the receiver knows were lost (:meth:`repair`).

        aux: ``repaired`` (N_cav, C, H, W) and ``log_scale`` (N_cav, 1, H, W) or None when LCRN
        is on (``uncertainty`` is the same log-scale, the contract's name), else empty.
        """
        record_len = torch.as_tensor(record_len, dtype=torch.long, device=features.device).reshape(-1)
        aux: dict = {}
        uncertainty = None
        state = {}
        if self.lcrn is not None:
            cav = torch.nonzero(non_ego_mask(record_len)).reshape(-1)
            aux = self.repair_parts(features[cav], None if erased is None else erased[cav])
            features = features.index_copy(0, cav, aux["repaired"])
            aux["uncertainty"] = aux["log_scale"]
            uncertainty = self.fusion_uncertainty(aux["log_scale"])
            if self.cfg.fusion.clean_norm:   # judged on every CAV received, before any is left out
                state["clean"] = self.clean_frames(record_len, aux["log_scale"],
                                                   None if erased is None else erased[cav])
            if self.cfg.fusion.min_intact_share > 0 and cav.numel() > 0:
                features, record_len, uncertainty = self._drop_lost_cavs(features, record_len, cav,
                                                                         aux["log_scale"], uncertainty)
        fused = self.fusion(features, record_len, uncertainty=uncertainty, **state)
        return fused, aux

    @staticmethod
    def intact_shares(log_scale: torch.Tensor) -> torch.Tensor:
        """(N,) each repaired CAV feature's predicted intact share: the element-aware LCRN's
        exp(-log_scale) averaged over its map (clean features score ~0.97-1)."""
        return torch.exp(-log_scale).mean(dim=(1, 2, 3))

    def clean_frames(self, record_len: torch.Tensor, log_scale: torch.Tensor | None,
                     erased: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) bool: the samples with at least one CAV, every one of them predicted intact (share
        >= ``fusion.clean_norm_share``) and, where the receiver knows erasures (``erased`` (N, C, H, W)
        of the CAVs, the packet channel's missing bytes), none erased: those a ``fusion.clean_norm``
        batch norm normalises with its clean statistics. The known erasures count whatever
        ``lcrn.known_erasures`` says, because a blind repair can take zero-filled holes for intact
        zeros (half a clean feature is exact zeros). One rule for offline batches and the runtime."""
        record_len = torch.as_tensor(record_len, dtype=torch.long, device=self.anchors.device).reshape(-1)
        n = 0 if log_scale is None else log_scale.shape[0]
        if n == 0:
            return torch.zeros(record_len.numel(), dtype=torch.bool, device=record_len.device)
        sample = sample_index(record_len)[non_ego_mask(record_len)]
        doubtful = self.intact_shares(log_scale) < self.cfg.fusion.clean_norm_share
        if erased is not None:
            doubtful = doubtful | erased.flatten(1).any(1)
        doubtful = doubtful.long()
        cavs = torch.bincount(sample, minlength=record_len.numel())
        doubtful_cavs = torch.zeros_like(cavs).index_add(0, sample, doubtful)
        return (cavs > 0) & (doubtful_cavs == 0)

    def usable_cavs(self, log_scale: torch.Tensor | None) -> torch.Tensor:
        """(N,) bool: which repaired CAV features are fused. With ``fusion.min_intact_share`` a CAV
        whose predicted intact share (the element-aware LCRN's exp(-log_scale), averaged over its
        map) is below it is left out; otherwise all. One rule for offline batches and the runtime."""
        n = 0 if log_scale is None else log_scale.shape[0]
        keep = torch.ones(n, dtype=torch.bool, device=self.anchors.device)
        if self.cfg.fusion.min_intact_share > 0 and n:
            keep = self.intact_shares(log_scale) >= self.cfg.fusion.min_intact_share
        return keep

    def _drop_lost_cavs(self, features, record_len, cav, log_scale, uncertainty):
        """Features, record_len and fusion uncertainty without the CAVs ``usable_cavs`` rejects."""
        keep_cav = self.usable_cavs(log_scale)
        if bool(keep_cav.all()):
            return features, record_len, uncertainty
        keep = torch.ones(features.shape[0], dtype=torch.bool, device=features.device)
        keep[cav] = keep_cav
        record_len = torch.bincount(sample_index(record_len)[keep], minlength=record_len.numel())
        return features[keep], record_len, (None if uncertainty is None else uncertainty[keep_cav])

    def known_erasures(self, erased: torch.Tensor | None) -> torch.Tensor | None:
        """What the LCRN is told of the receiver's known erasures (N, C, H, W): ``erased`` with
        ``lcrn.known_erasures`` on, else None (the rule in one place: offline and the runtime)."""
        return erased if self.cfg.lcrn.known_erasures and erased is not None else None

    def repair(self, cav_features: torch.Tensor, erased: torch.Tensor | None = None):
        """LCRN repair of received CAV features (N, C, H, W) -> (repaired, log-scale (N, 1, H, W)
        or None); without LCRN the features as they are and None. ``erased`` (N, C, H, W) bool:
        the elements whose bytes never arrived (used with ``lcrn.known_erasures``)."""
        if self.lcrn is None:
            return cav_features, None
        known = self.known_erasures(erased)   # None unless the element-aware LCRN takes them
        return self.lcrn(cav_features) if known is None else self.lcrn(cav_features, known)

    def repair_parts(self, cav_features: torch.Tensor, erased: torch.Tensor | None = None) -> dict:
        """LCRN outputs of received CAV features: ``repaired``, ``log_scale`` and, for the
        element-aware LCRN with CAVs present, ``lost_logits`` and ``kept`` (see models/repair/lcrn.py)."""
        if isinstance(self.lcrn, ElementLCRN) and cav_features.shape[0] > 0:
            return self.lcrn.repair_parts(cav_features, self.known_erasures(erased))
        repaired, log_scale = self.repair(cav_features, erased)
        return {"repaired": repaired, "log_scale": log_scale}

    def fusion_uncertainty(self, log_scale):
        """What the fusion module receives as ``uncertainty``: the LCRN log-scale when
        ``fusion.uncertainty`` is on, else None."""
        return log_scale if self.cfg.fusion.uncertainty else None

    def head(self, fused: torch.Tensor):
        """(B, C, H, W) -> (cls (B, n_a, H, W), reg (B, 7 n_a, H, W))."""
        return self.anchor_head(fused)

    def forward(self, batch: dict, channel: ChannelStep | None = None) -> dict:
        """Run the detector on a batch (data.batch / data.dataset layout).

        Args:
            channel: the channel between encode and fuse (``channel.offline.channel_step``); None:
                every feature arrives as it was sent.
        Returns:
            dict with ``cls``, ``reg``, ``record_len``, ``clean`` (A, C, H, W) shared features
            before the channel, ``received`` (after it), the channel step's other entries
            (``p_used`` (A,), ``lost_mask``), ``cav_index`` and the fusion aux (``repaired``,
            ``log_scale`` with LCRN).
        """
        return self.forward_features(self.encode_batch(batch), batch["record_len"], channel)

    def encode_batch(self, batch: dict) -> torch.Tensor:
        """The clean shared features (A, C, H, W) of a batch (step 1 of the data flow)."""
        dev = self.anchors.device
        num_agents = int(torch.as_tensor(batch["record_len"]).sum())
        return self.encode(torch.as_tensor(batch["voxels"], device=dev),
                           torch.as_tensor(batch["num_points"], device=dev),
                           torch.as_tensor(batch["coords"], device=dev), num_agents)

    def forward_features(self, clean: torch.Tensor, record_len, channel: ChannelStep | None = None) -> dict:
        """Steps 2-4 (channel, repair + fusion, head) on already encoded clean features; the
        same output dict as :meth:`forward`. Lets an evaluation encode a frame once and run it
        under several channels."""
        if channel is not None and not callable(channel):
            raise ConfigError(f"detector: channel must be a channel step (channel.offline.channel_step) or None, "
                              f"got {channel!r}")
        dev = self.anchors.device
        record_len = torch.as_tensor(record_len, dtype=torch.long).reshape(-1)
        if not self.cfg.fusion.cavs:
            clean, record_len = ego_only_features(clean, record_len)
        sent = {"received": clean} if channel is None else channel(clean, record_len)
        rl_dev = record_len.to(dev)
        fused, aux = self.fuse(sent["received"], rl_dev, sent.get("erased"))
        cls, reg = self.head(fused)
        out = {"cls": cls, "reg": reg, "record_len": rl_dev, "clean": clean, **sent,
               "cav_index": torch.nonzero(non_ego_mask(rl_dev)).reshape(-1)}
        out.update(aux)
        return out

    # ------------------------------------------------------------------ training / inference
    def loss(self, out: dict, batch: dict):
        """(total, parts) with parts ``cls``, ``reg``, ``det``, ``repair``, ``total`` (tensors)."""
        lc = self.cfg.loss
        dev = out["cls"].device
        gt = torch.as_tensor(batch["gt_boxes"], dtype=torch.float32, device=dev)
        mask = torch.as_tensor(batch["gt_mask"], dtype=torch.bool, device=dev)
        labels, targets = assign_targets(self.anchors, gt, mask, self.cfg.head.pos_iou, self.cfg.head.neg_iou)
        logits, codes = flatten_outputs(out["cls"], out["reg"])
        cls = sigmoid_focal_loss(logits, labels, lc.focal_alpha, lc.focal_gamma)
        reg = smooth_l1_box_loss(codes, targets, labels, lc.smooth_l1_beta)
        det = lc.cls_weight * cls + lc.reg_weight * reg
        repair = det.new_zeros(())
        lost_bce = det.new_zeros(())
        if self.lcrn is not None and out.get("repaired") is not None and out["repaired"].shape[0] > 0:
            clean_cav = out["clean"][out["cav_index"]].detach()
            repair = repair_l1_loss(out["repaired"], clean_cav)
            if out.get("lost_logits_stages") is not None:
                lost = out.get("lost_mask")  # no channel step: nothing was lost
                truth = (torch.zeros_like(out["repaired"], dtype=torch.bool) if lost is None
                         else lost[out["cav_index"]])
                stages = out["lost_logits_stages"]
                lost_bce = sum(lost_mask_bce(logits, truth) for logits in stages) / len(stages)
            elif out.get("log_scale") is not None:
                repair = repair + repair_laplace_nll(out["repaired"].detach(), clean_cav, out["log_scale"])
        total = lc.det_weight * det + lc.repair_weight * repair + lc.mask_weight * lost_bce
        return total, {"cls": cls, "reg": reg, "det": det, "repair": repair, "mask": lost_bce, "total": total}

    @torch.no_grad()
    def decode(self, out: dict):
        """Per sample (boxes (K, 7) np.float32 in the ego frame, scores (K,) np.float32)."""
        pp = self.cfg.postprocess
        return decode_predictions(out["cls"], out["reg"], self.anchors, pp.score_threshold, pp.nms_iou,
                                  pp.max_boxes)


def seeded_detector(cfg: ExperimentConfig, seed: int) -> CooperativeDetector:
    """A detector whose initial weights depend on ``seed`` alone (every rank and every rerun of a
    training run start from the same weights). torch's module init draws from the global CPU
    generator and takes no generator argument, so that generator is seeded inside
    ``torch.random.fork_rng``: the caller's global random state is left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.default_generator.manual_seed(int(seed))
        return CooperativeDetector(cfg)
