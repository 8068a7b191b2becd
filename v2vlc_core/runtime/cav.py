"""CAV side of the runtime: one LiDAR scan -> the shared feature on the ego grid -> wire payload.

The steps are exactly those of offline evaluation (``scenes.cooperative.build_cooperative_frame``
then ``data.batch.make_batch(train=False)`` then ``CooperativeDetector.encode``), called through
the same functions, so a CAV node's feature equals the offline single-agent encode of that CAV bit
for bit (raw codec). Against the offline multi-agent batch (agents stacked, BatchNorm in eval
mode so agents are independent) only the float order of the batched convolutions differs:
measured 0 to 1.5e-8 max abs on the CPU-scale model (tests/test_runtime_core_pipeline.py).

1. :func:`points_to_ego_frame`: own-car points removed in the sensor's own frame
   (``cooperative.remove_own_points``), then projected into the ego LiDAR frame with
   ``poses.transform_points(poses.x1_to_x2(sensor_pose, ego_pose), .)`` and cast to float32.
2. :func:`pillarize_test`: ``pillars.pillarize`` with the test-mode settings
   (``max_pillars_test``, no random subset), as ``make_batch(train=False)``.
3. :func:`encode_pillars`: ``model.encode`` with one agent -> ``(1, C, H, W)``.
4. ``channel.codec.encode_tensor`` -> :class:`FeaturePayload` (the fields of ``msgs/FeatureMap``).

No ROS here: the CAV node converts PointCloud2 / poses to numpy and the payload to the message.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..channel.codec import CODECS, CodecError, encode_tensor
from ..data.pillars import Pillars, pillarize
from ..errors import V2VLCError
from ..scenes.cooperative import project_to_ego, remove_own_points


class RuntimeInputError(V2VLCError):
    """An input of a runtime processor (points, pose, feature tensor) is malformed."""


@dataclass
class FeaturePayload:
    """What a CAV publishes for one scan (the tensor fields of ``msgs/FeatureMap``).

    dtype: element type of the decoded tensor (always ``"float32"``).
    shape: ``(C, H, W)``.
    codec: codec name (``channel.codec.CODECS``); codec_params: its parameters as a JSON string.
    data: the encoded bytes.
    timings: milliseconds per stage: ``project_ms``, ``pillarize_ms``, ``encode_ms``,
        ``codec_ms``, ``total_ms``.
    num_points: points left after own-car removal (before the range crop);
    num_pillars: pillars encoded.
    """

    dtype: str
    shape: tuple
    codec: str
    codec_params: str
    data: bytes
    timings: dict = field(default_factory=dict)
    num_points: int = 0
    num_pillars: int = 0


def _check_points(points, where: str) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 4:
        raise RuntimeInputError(f"{where}: points must be (N, 4) [x, y, z, intensity], got shape {pts.shape}")
    return pts


def _check_pose(pose, where: str) -> np.ndarray:
    arr = np.asarray(pose, dtype=np.float64).reshape(-1)
    if arr.shape != (6,) or not np.isfinite(arr).all():
        raise RuntimeInputError(f"{where}: pose must be 6 finite numbers [x, y, z, roll, yaw, pitch], "
                                f"got {np.asarray(pose).tolist()!r}")
    return arr


def points_to_ego_frame(points_sensor, sensor_pose6, ego_pose6) -> np.ndarray:
    """Raw sensor-frame points (N, 4) of a vehicle -> (N', 4) float32 in the ego LiDAR frame.

    Input checks, then ``cooperative.project_to_ego`` - the same function offline samples use.
    For the ego itself pass its pose twice: offline evaluation applies that (numerically
    near-identity) transform to the ego's points too.
    """
    pts = _check_points(points_sensor, "points_to_ego_frame")
    sp = _check_pose(sensor_pose6, "points_to_ego_frame: sensor pose")
    ep = _check_pose(ego_pose6, "points_to_ego_frame: ego pose")
    return project_to_ego(pts, sp, ep)


def pillarize_test(points_ego: np.ndarray, cfg) -> Pillars:
    """Pillars of one agent with the evaluation settings (``make_batch(train=False)``)."""
    pc = cfg.pillars
    return pillarize(points_ego, pc.lidar_range, pc.voxel_size, pc.max_points_per_pillar,
                     pc.max_pillars_test, rng=None)


@torch.no_grad()
def encode_pillars(model, pillars: Pillars, device=None) -> torch.Tensor:
    """``model.encode`` of one agent's pillars -> (1, C, H, W) float32 (agent index 0)."""
    dev = device if device is not None else model.anchors.device
    coords = np.zeros((len(pillars), 3), dtype=np.int64)  # make_batch's layout: [agent, iy, ix]
    coords[:, 1:] = pillars.coords
    return model.encode(torch.from_numpy(pillars.voxels).to(dev),
                        torch.from_numpy(pillars.num_points.astype(np.int32)).to(dev),
                        torch.from_numpy(coords).to(dev), 1)


def warm_up_scan(cfg, n: int = 4000, seed: int = 0) -> np.ndarray:
    """A seeded synthetic scan (n, 4) inside the pillar range, for warming a processor up."""
    r = cfg.pillars.lidar_range
    rng = np.random.default_rng(seed)
    lo, hi = np.array([r[0], r[1], r[2], 0.0]), np.array([r[3], r[4], r[5], 1.0])
    return (lo + (hi - lo) * rng.random((n, 4))).astype(np.float32)


def scan_feature(model, cfg, points_sensor, sensor_pose6=None, ego_pose6=None,
                 timings: dict | None = None) -> torch.Tensor:
    """One vehicle's scan -> its shared feature (1, C, H, W) on the ego grid: steps 1-3 above.

    With the poses the points go through :func:`points_to_ego_frame` (for the ego itself pass
    its pose twice: the near-identity transform offline evaluation applies too); without them
    only the own-car points are removed and the sensor frame is kept. ``timings`` (optional
    dict) receives ``project_ms``, ``pillarize_ms``, ``encode_ms``, ``num_points`` (after the
    own-car removal) and ``num_pillars``.
    """
    t0 = time.perf_counter()
    if sensor_pose6 is None:
        pts = remove_own_points(_check_points(points_sensor, "scan_feature").astype(np.float32, copy=False))
    else:
        pts = points_to_ego_frame(points_sensor, sensor_pose6, ego_pose6)
    t1 = time.perf_counter()
    pil = pillarize_test(pts, cfg)
    t2 = time.perf_counter()
    feat = encode_pillars(model, pil)
    if timings is not None:
        timings.update(project_ms=(t1 - t0) * 1e3, pillarize_ms=(t2 - t1) * 1e3,
                       encode_ms=(time.perf_counter() - t2) * 1e3, num_points=len(pts), num_pillars=len(pil))
    return feat


class CavProcessor:
    """The CAV node's computation: scan + poses -> :class:`FeaturePayload`.

    Args:
        model: a ``CooperativeDetector`` (e.g. from ``checkpoint.load_model``); it is switched to
            eval mode (BatchNorm running statistics - what offline evaluation uses).
        cfg: its ``ExperimentConfig`` (pillar settings, feature shape).
        codec: wire codec, one of ``channel.codec.CODECS`` (``"raw"`` is exact).

    Use :meth:`process` for the message payload, :meth:`feature` for the tensor alone.
    """

    def __init__(self, model, cfg, codec: str = "raw"):
        if codec not in CODECS:
            raise CodecError(f"CavProcessor: unknown codec {codec!r}; known: {', '.join(CODECS)}")
        self.model = model.eval()
        self.cfg = cfg
        self.codec = codec
        self.shape = tuple(int(s) for s in cfg.feature_shape)

    def warm_up(self) -> float:
        """Run one synthetic scan through :meth:`process`: the first call of each convolution
        sets up its kernels, which would otherwise land on the first real frame (0.03-0.07 s per
        CAV node here, the log line says). Returns the seconds it took."""
        t0 = time.perf_counter()
        pose = [0.0, 0.0, 1.8, 0.0, 0.0, 0.0]
        self.process(warm_up_scan(self.cfg), pose, pose)
        return time.perf_counter() - t0

    def feature(self, points_sensor, cav_pose6, ego_pose6, timings: dict | None = None) -> torch.Tensor:
        """The shared feature (C, H, W) float32 of this CAV's scan on the ego grid
        (:func:`scan_feature`; ``timings`` as there)."""
        return scan_feature(self.model, self.cfg, points_sensor, cav_pose6, ego_pose6, timings)[0]

    def process(self, points_sensor, cav_pose6, ego_pose6) -> FeaturePayload:
        """Scan (N, 4) in the CAV's sensor frame + CAV and ego LiDAR poses (6,) at the scan
        stamp -> the encoded feature payload (see :class:`FeaturePayload`)."""
        t0 = time.perf_counter()
        info: dict = {}
        feat = self.feature(points_sensor, cav_pose6, ego_pose6, timings=info)
        t1 = time.perf_counter()
        data, params = encode_tensor(feat.detach().cpu().numpy(), self.codec)
        t2 = time.perf_counter()
        timings = {k: info[k] for k in ("project_ms", "pillarize_ms", "encode_ms")}
        timings.update(codec_ms=(t2 - t1) * 1e3, total_ms=(t2 - t0) * 1e3)
        return FeaturePayload(dtype="float32", shape=tuple(int(s) for s in feat.shape), codec=self.codec,
                              codec_params=json.dumps(params, sort_keys=True), data=data, timings=timings,
                              num_points=int(info["num_points"]), num_pillars=int(info["num_pillars"]))
