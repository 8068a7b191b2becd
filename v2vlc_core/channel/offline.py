"""The channel of the offline pipelines: training, evaluation and the benches corrupt the shared
features between the detector's ``encode`` and ``fuse`` through :func:`channel_step`.

The detector knows no channel (``models.detector.CooperativeDetector.forward(batch, channel)``
calls whatever step it is handed); this module is the one place that binds the paper's
feature-level channel (``channel.corruption.corrupt_shared``: non-ego agents only, the ego
bit-identical) to it. Through the ROS graph the V2V link applies the channel instead.
"""

from __future__ import annotations

import json

import numpy as np
import torch

from ..config import ExperimentConfig
from .corruption import corrupt_shared, draw_intact, ego_indices
from .spec import LOSSY, MIXED, PACKET, ChannelSpec


def _cav_rows(features: torch.Tensor, record_len: torch.Tensor):
    """(index, numpy array) of every CAV (non-ego) row of the stacked agents."""
    egos = set(ego_indices(record_len, features.shape[0]).tolist())
    for i in range(features.shape[0]):
        if i not in egos:
            yield i, features[i].detach().cpu().numpy()


def _rows_where(rows: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a``'s rows where the bool vector ``rows`` (one per stacked agent) holds, else ``b``'s."""
    return torch.where(rows.view(-1, *([1] * (a.dim() - 1))), a, b)


def codec_round_trip(features: torch.Tensor, record_len: torch.Tensor, codec: str) -> torch.Tensor:
    """The CAV rows of ``features`` encoded with ``codec`` (``channel.codec``, as the CAV node
    sends them) and decoded (as the ego reads them); the ego rows untouched. ``raw`` is exact."""
    if codec == "raw":
        return features
    from .codec import decode_tensor, encode_tensor

    out = features.clone()
    for i, arr in _cav_rows(features, record_len):
        payload, params = encode_tensor(arr, codec)
        dec, _ = decode_tensor(payload, "float32", arr.shape, codec, params)
        out[i] = torch.from_numpy(np.asarray(dec, dtype=np.float32)).to(features.device)
    return out


#: bytes of a FeatureMap around its data on the wire (CDR; measured on the runtime's feature with
#: the raw codec: 188 in all): the header, ids, shape and codec fields before, missing_ranges and
#: the sender pose after. The offline packet channel frames the tensor with them: a lost fragment
#: there loses the message, as the graph's link finds (it cannot parse it). The codec's parameters
#: are part of the head: it grows by their JSON's length beyond raw's (measured: int8 176 bytes,
#: sparse+int8 of the runtime feature 584).
FEATURE_HEADER_BYTES, FEATURE_TRAILER_BYTES = 128, 60
_RAW_PARAMS_CHARS = len('{"codec": "raw"}')


def feature_head_bytes(params: dict) -> int:
    """The bytes of a FeatureMap before its data, for a payload with codec ``params``."""
    return FEATURE_HEADER_BYTES + max(0, len(json.dumps(params, sort_keys=True)) - _RAW_PARAMS_CHARS)


def packet_loss(features: torch.Tensor, record_len: torch.Tensor, spec, rng: np.random.Generator,
                codec: str = "raw", pers=None, layout: str = "chw"):
    """The link's packet channel offline, with its own code (``channel.link.PacketStream``:
    fragmentation, Bernoulli / Gilbert-Elliott fragment loss, reassembly): each CAV feature is
    encoded with ``codec``, sent as one message behind :data:`FEATURE_HEADER_BYTES` of header, and
    decoded from what arrived; the header and trailer are its envelope (sent ``envelope_copies``
    times, as the link sends them), and a message whose envelope bytes were lost is lost whole
    (the ego cannot read it). Returns ``(received (A,C,H,W), share lost (A,), lost mask (A,C,H,W))``; the
    ego rows are untouched. ``codec``: any but zlib (a zlib stream is unreadable after a hole);
    a sparse codec loses the blocks a lost fragment touches.
    ``pers``: per agent a Bernoulli fragment loss probability instead of ``spec.per`` (training).
    ``layout``: the element order on the wire (``channel.codec.LAYOUTS``)."""
    import dataclasses

    from .codec import decode_tensor, encode_tensor
    from .link import PacketStream

    if codec.startswith("zlib"):
        raise ValueError(f"packet channel offline: codec {codec!r} cannot be read after a lost fragment")
    out, share = features.clone(), torch.zeros(features.shape[0])
    lost = torch.zeros(features.shape, dtype=torch.bool)
    for i, arr in _cav_rows(features, record_len):
        payload, params = encode_tensor(arr, codec, layout)
        sp = spec if pers is None else dataclasses.replace(spec, per=float(pers[i]))
        h = feature_head_bytes(params)
        tx = PacketStream(sp, rng).transmit(bytes(h) + payload + bytes(FEATURE_TRAILER_BYTES), i,
                                            envelope=(h, FEATURE_TRAILER_BYTES))
        end = h + len(payload)
        if tx.payload is None or any(s < h or e > end for s, e in tx.missing):
            out[i], lost[i] = 0.0, True
        else:
            dec, valid = decode_tensor(tx.payload[h:end], "float32", arr.shape, codec, params,
                                       missing_ranges=[(s - h, e - h) for s, e in tx.missing])
            out[i] = torch.from_numpy(np.asarray(dec, dtype=np.float32))
            if valid is not None:
                lost[i] = torch.from_numpy(~np.asarray(valid, dtype=bool))
        share[i] = lost[i].float().mean()   # 0 when every fragment arrived (only the codec acted)
    return out.to(features.device), share.to(features.device), lost.to(features.device)


def channel_step(cfg: ExperimentConfig, mode: str = "ideal", p: float | None = None,
                 generator: torch.Generator | None = None, ideal_share: float = 0.0, codec: str = "raw",
                 packet=None, layout: str = "chw", ideal_unit: str = "cav"):
    """The ``channel`` argument of ``CooperativeDetector.forward`` / ``forward_features``.

    Args:
        cfg: the experiment config (its ``channel.value_range``: ``"auto"`` or ``[lo, hi]``).
        mode: ``"ideal"``, ``"lossy"`` or ``"ch_lossy"`` (checked by ``corrupt_shared`` on each call),
            ``"packet"``, or ``"mixed"`` (training): each CAV feature takes the packet channel
            (as below, ``packet`` None) with probability ``channel.train_packet_share``, else
            Lossy with ``p``; the two are drawn for every row and one kept per row.
        p: loss probability; None draws p ~ U[0, 1] per CAV on every call (training).
        generator: the channel's torch.Generator (required unless ideal); each call draws from it
            in the order of the calls, so a seeded run repeats.
        ideal_share: with ``p=None``, the share of CAVs that arrive intact (training curriculum);
            ``ideal_unit``: drawn per CAV or per frame (``corruption.draw_intact``).
        codec: the feature codec the CAVs send with (:func:`codec_round_trip` before the channel);
            ``layout``: its element order on the wire (what a lost fragment takes; packet mode).
        packet: for mode ``"packet"``, its ``channel.spec.ChannelSpec`` (per / Gilbert-Elliott, mtu):
            :func:`packet_loss`, its fragment losses drawn from a numpy generator seeded from
            ``generator`` on each call. None (training, validation): per ~ U[0, channel.train_per_max]
            per CAV feature, ``ideal_share`` of them intact, fragments of ``channel.mtu`` bytes.
    Returns:
        ``step(clean (A, C, H, W), record_len (B,)) -> {"received", "p_used", "lost_mask"}``
        (``corrupt_shared``'s three results under those names); the packet mode adds
        ``"erased"``, the lost mask as the receiver knows it (under Lossy it knows nothing).
    """
    vr = cfg.channel.value_range
    value_range = vr if vr == "auto" else tuple(vr)

    def step(clean: torch.Tensor, record_len: torch.Tensor) -> dict:
        if mode == MIXED:
            return mixed_step(clean, record_len)
        if mode == PACKET:
            return packet_step(clean, record_len)
        return lossy_step(clean, record_len, mode)

    def mixed_step(clean: torch.Tensor, record_len: torch.Tensor) -> dict:
        by_packet = torch.rand(clean.shape[0], generator=generator) < cfg.channel.train_packet_share
        # drawn per frame, the intact draw must cover the frame's rows of both channels at once: two
        # draws, one per channel, would leave a frame whole only when both fall on it
        per_frame = ideal_share > 0 and ideal_unit == "frame"
        each = 0.0 if per_frame else ideal_share
        lossy = lossy_step(clean, record_len, intact_share=each)
        packet_out = packet_step(clean, record_len, intact_share=each)
        by_packet = by_packet.to(clean.device)
        out = {"received": _rows_where(by_packet, packet_out["received"], lossy["received"]),
               "p_used": torch.where(by_packet, packet_out["p_used"], lossy["p_used"]),
               "lost_mask": _rows_where(by_packet, packet_out["lost_mask"], lossy["lost_mask"]),
               # the receiver knows the packet rows' erasures; of a Lossy row it knows nothing
               "erased": _rows_where(by_packet, packet_out["erased"], torch.zeros_like(packet_out["erased"]))}
        if per_frame:
            intact = draw_intact(record_len, torch.arange(clean.shape[0]), ideal_share, ideal_unit, generator)
            intact = intact.to(clean.device)
            out = {"received": _rows_where(intact, codec_round_trip(clean, record_len, codec), out["received"]),
                   "p_used": out["p_used"].masked_fill(intact, 0.0),
                   "lost_mask": _rows_where(intact, torch.zeros_like(out["lost_mask"]), out["lost_mask"]),
                   "erased": _rows_where(intact, torch.zeros_like(out["erased"]), out["erased"])}
        return out

    def packet_step(clean: torch.Tensor, record_len: torch.Tensor, intact_share: float = ideal_share) -> dict:
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        pers, spec = None, packet
        if packet is None:   # training: per ~ U[0, train_per_max] per CAV, a share of them intact
            spec = ChannelSpec(mode=PACKET, mtu=cfg.channel.mtu)
            pers = torch.rand(clean.shape[0], generator=generator) * cfg.channel.train_per_max
            if intact_share > 0:
                rows = torch.arange(clean.shape[0])
                pers = pers.masked_fill(draw_intact(record_len, rows, intact_share, ideal_unit, generator), 0.0)
        received, share, lost = packet_loss(clean, record_len, spec, np.random.default_rng(seed), codec,
                                            None if pers is None else pers.tolist(), layout)
        # the receiver knows which bytes never arrived (missing_ranges): its erasures
        return {"received": received, "p_used": share, "lost_mask": lost, "erased": lost}

    def lossy_step(clean: torch.Tensor, record_len: torch.Tensor, feature_mode: str = LOSSY,
                   intact_share: float = ideal_share) -> dict:
        sent = codec_round_trip(clean, record_len, codec)
        received, p_used, lost = corrupt_shared(sent, record_len, feature_mode, p=p, value_range=value_range,
                                                generator=generator, ideal_share=intact_share, ideal_unit=ideal_unit)
        return {"received": received, "p_used": p_used, "lost_mask": lost}

    return step
