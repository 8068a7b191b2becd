"""Runtime core vs offline evaluation on a tiny synthetic scenario: the CAV feature, the fused
detections and the ego-only output must match what `eval.evaluate.run_inference` computes."""

import json

import numpy as np
import pytest
import torch
from runtime_util import fuse_frame

from v2vlc_core.channel.codec import decode_tensor
from v2vlc_core.config import load_config
from v2vlc_core.data.batch import make_batch
from v2vlc_core.models.detector import CooperativeDetector
from v2vlc_core.runtime import (
    CavProcessor,
    EgoProcessor,
    FeatureFields,
    FeatureValidator,
    RuntimeInputError,
    points_to_ego_frame,
)
from v2vlc_core.scenes.cooperative import build_cooperative_frame
from v2vlc_core.scenes.opv2v import Scenario, write_cav_frame

POSES = {0: [10.0, 20.0, 1.9, 0.0, 30.0, 0.0],
         3: [25.0, 18.0, 1.9, 0.5, 200.0, -1.0],
         7: [0.0, 35.0, 1.9, 0.0, -80.0, 0.3]}


def _scan(rng, n=4000):
    pts = np.stack([rng.uniform(-45, 45, n), rng.uniform(-25, 25, n), rng.uniform(-2.8, 0.5, n),
                    rng.uniform(0, 1, n)], 1).astype(np.float32)
    pts[:200, 0] = rng.uniform(-1.9, 2.9, 200)  # some points on the own car (removed)
    pts[:200, 1] = rng.uniform(-1.0, 1.0, 200)
    return pts


def _firing_detector(config: str):
    """(cfg, a seeded eval-mode CooperativeDetector of ``config``) whose head fires on a few % of
    the anchors, so decode and NMS are exercised."""
    cfg = load_config(config)
    torch.manual_seed(0)
    model = CooperativeDetector(cfg).eval()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        model.anchor_head.cls.weight.normal_(0, 1.0, generator=g)
        model.anchor_head.cls.bias.fill_(-1.5)
        model.anchor_head.reg.weight.normal_(0, 0.05, generator=g)
    return cfg, model


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("rt") / "scen"
    rng = np.random.default_rng(0)
    car = {"location": [18.0, 22.0, 0.0], "center": [0.0, 0.0, 0.8], "extent": [2.0, 0.9, 0.8],
           "angle": [0.0, 15.0, 0.0]}
    for cid, pose in POSES.items():
        write_cav_frame(root, cid, 0, _scan(rng), {"lidar_pose": pose, "vehicles": {100: car}})
    cfg, model = _firing_detector("cpu_v2vam_lcrn")
    frame = build_cooperative_frame(Scenario(root), 0, max_cav=cfg.data.max_cav, comm_range=cfg.data.comm_range)
    assert frame.cav_ids == [0, 3, 7]
    batch = make_batch([frame.points_ego], [frame.gt_boxes], cfg, train=False)
    with torch.no_grad():
        out = model(batch)
        offline = model.decode(out)[0]
        ego_batch = make_batch([frame.points_ego[:1]], [frame.gt_boxes], cfg, train=False)
        offline_ego = model.decode(model(ego_batch))[0]
    assert len(offline[0]) > 0, "test model must produce boxes"
    # the runtime side, computed once: CAV payloads (raw codec) and the ego's own feature
    cav = CavProcessor(model, cfg, codec="raw")
    ego_pose = frame.frames[0].lidar_pose
    payloads = {str(f.cav_id): cav.process(f.points, f.lidar_pose, ego_pose) for f in frame.frames[1:]}
    own = EgoProcessor(model, cfg).own_feature(frame.frames[0].points, ego_pose)
    return {"cfg": cfg, "model": model, "frame": frame, "clean": out["clean"], "offline": offline,
            "offline_ego": offline_ego, "payloads": payloads, "own": own}


def test_projection_matches_offline_points(setup):
    fr = setup["frame"]
    ego_pose = fr.frames[0].lidar_pose
    for i, f in enumerate(fr.frames):
        pts = points_to_ego_frame(f.points, f.lidar_pose, ego_pose)
        assert pts.dtype == np.float32
        assert np.array_equal(pts, fr.points_ego[i])


def test_cav_feature_equals_offline_encode(setup):
    cfg, model, fr = setup["cfg"], setup["model"], setup["frame"]
    for i, cid in enumerate(fr.cav_ids[1:], start=1):
        pay = setup["payloads"][str(cid)]
        assert pay.dtype == "float32" and pay.shape == cfg.feature_shape and pay.codec == "raw"
        assert set(pay.timings) == {"project_ms", "pillarize_ms", "encode_ms", "codec_ms", "total_ms"}
        assert pay.num_pillars > 0
        arr, mask = decode_tensor(pay.data, pay.dtype, pay.shape, pay.codec, json.loads(pay.codec_params))
        assert mask is None
        feat = torch.from_numpy(arr)
        if i == 1:  # bit for bit against the offline single-agent encode of the frame's points
            single = make_batch([[fr.points_ego[i]]], [fr.gt_boxes], cfg, train=False)
            with torch.no_grad():
                ref1 = model.encode(single["voxels"], single["num_points"], single["coords"], 1)[0]
            assert torch.equal(feat, ref1)
        # against the offline multi-agent batch: BatchNorm is in eval mode, so agents are
        # independent; only the batched convolutions' float order could differ (measured: 0)
        diff = (feat - setup["clean"][i]).abs().max().item()
        print(f"CAV {cid}: max |runtime - offline batched encode| = {diff:.3g}")
        assert diff <= 1e-5


def test_detect_all_cavs_equals_offline(setup):
    cfg, model = setup["cfg"], setup["model"]
    ego = EgoProcessor(model, cfg)
    own = setup["own"]
    diff = (own[0] - setup["clean"][0]).abs().max().item()
    print(f"ego own feature: max |runtime - offline batched encode| = {diff:.3g}")
    assert diff <= 1e-5
    val = FeatureValidator(cfg.feature_shape, ["3", "7"], "0", max_age_s=0.5)
    cavs = []
    for seq, cid in enumerate(["7", "3"]):  # arrival order must not matter
        pay = setup["payloads"][cid]
        msg = FeatureFields(sender_id=cid, ego_id="0", stamp_ns=10**9, seq=seq, dtype=pay.dtype,
                            shape=pay.shape, codec=pay.codec, codec_params=pay.codec_params, data=pay.data)
        feat, mask = val.validate(msg, now_ns=10**9)
        cavs.append((cid, feat, mask))
    det = fuse_frame(ego, own, cavs)
    assert det.fused_ids == ["3", "7"]
    assert set(det.timings) == {"intra_ms", "prepare_wait_ms", "prepare_ms", "prepare_last_ms", "fuse_ms", "head_ms",
                                "decode_ms"}
    ref_boxes, ref_scores = setup["offline"]
    assert det.boxes.shape == ref_boxes.shape and len(ref_boxes) > 0
    print(f"fused: {len(ref_boxes)} boxes, max |box diff| = {np.abs(det.boxes - ref_boxes).max():.3g}")
    np.testing.assert_allclose(det.boxes, ref_boxes, atol=1e-4, rtol=0)
    np.testing.assert_allclose(det.scores, ref_scores, atol=1e-5, rtol=0)


def test_ego_only_equals_offline_record_len_one(setup):
    cfg, model, fr = setup["cfg"], setup["model"], setup["frame"]
    ego = EgoProcessor(model, cfg)
    det = fuse_frame(ego, setup["own"], [])
    ref_boxes, ref_scores = setup["offline_ego"]
    assert det.fused_ids == []
    assert det.boxes.shape == ref_boxes.shape
    np.testing.assert_allclose(det.boxes, ref_boxes, atol=1e-4, rtol=0)
    np.testing.assert_allclose(det.scores, ref_scores, atol=1e-5, rtol=0)
    # without the pose the ego->ego round-off is skipped; the feature stays within float noise
    no_pose = ego.own_feature(fr.frames[0].points)
    diff = (no_pose - setup["clean"][:1]).abs().max().item()
    print(f"ego feature without pose: max diff {diff:.3g}")
    assert diff <= 1e-5


class _SpyFusion(torch.nn.Module):
    """A fusion module that records the stacked agents it is given (no heavy compute)."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def forward(self, features, record_len, uncertainty=None):
        self.seen.append((features.clone(), record_len.clone()))
        return features[:1]


class _SpyModel(torch.nn.Module):
    """Stands in for the detector: a recording fusion (``fuse``: no repair), an empty decode."""

    def __init__(self, model):
        super().__init__()
        self.anchors = model.anchors
        self.fusion = _SpyFusion()

    @property
    def seen(self):
        return self.fusion.seen

    def fuse(self, features, record_len, erased=None):
        self.erased = erased
        return self.fusion(features, record_len), {}

    def head(self, fused):
        return fused[:, :2], fused[:, :14]

    def decode(self, out):
        return [(np.zeros((0, 7), np.float32), np.zeros(0, np.float32))]


def test_stacking_order_and_erasures(setup):
    cfg = setup["cfg"]
    spy = _SpyModel(setup["model"])
    ego = EgoProcessor(spy, cfg, cav_order=["7", "3"])
    own = setup["own"]
    f3, f7 = setup["clean"][1].clone(), setup["clean"][2].clone()
    mask = torch.ones(cfg.feature_shape, dtype=torch.bool)
    mask[:, :10] = False  # erased elements
    det = fuse_frame(ego, own, [("3", f3, mask), ("7", f7, None)])
    feats, rl = spy.seen[-1]
    assert det.fused_ids == ["7", "3"] and rl.tolist() == [3]
    assert torch.equal(feats[0], own[0]) and torch.equal(feats[1], f7)
    expect3 = f3.clone()
    expect3[~mask] = 0
    assert torch.equal(feats[2], expect3)
    # the known erasures go along (the model decides whether its repair uses them)
    assert not spy.erased[:2].any() and torch.equal(spy.erased[2], ~mask)
    # default order: the offline scene order (vehicles ascending, road-side units last)
    det = fuse_frame(EgoProcessor(spy, cfg), own[0], [("-1", f3, None), ("12", f7, None), ("3", f7, None)])
    assert det.fused_ids == ["3", "12", "-1"]


def test_detect_rejects_bad_inputs(setup):
    cfg, model = setup["cfg"], setup["model"]
    ego = EgoProcessor(_SpyModel(model), cfg)
    own = setup["own"]
    c, h, w = cfg.feature_shape
    with pytest.raises(RuntimeInputError):
        fuse_frame(ego, own, [("3", torch.zeros(c, h, w + 1), None)])
    with pytest.raises(RuntimeInputError):
        fuse_frame(ego, own, [("3", setup["clean"][1], None), ("3", setup["clean"][1], None)])
    with pytest.raises(RuntimeInputError):
        fuse_frame(ego, own, [("3", setup["clean"][1], torch.ones(c, h, 2, dtype=torch.bool))])
    with pytest.raises(RuntimeInputError):
        CavProcessor(model, cfg).process(np.zeros((5, 3), np.float32), POSES[3], POSES[0])
    with pytest.raises(RuntimeInputError):
        CavProcessor(model, cfg).process(np.zeros((5, 4), np.float32), [0, 0, 0], POSES[0])


def test_other_codecs_round_trip_through_validation(setup):
    cfg, model = setup["cfg"], setup["model"]
    ref = setup["clean"][1]
    val = FeatureValidator(cfg.feature_shape, ["3"], "0", max_age_s=1.0)
    for seq, codec in enumerate(["zlib+raw", "fp16", "int8", "zlib+int8"]):
        cav = CavProcessor(model, cfg, codec=codec)
        cav.feature = lambda *a, timings=None, **k: (timings.update(  # reuse the computed feature
            project_ms=0.0, pillarize_ms=0.0, encode_ms=0.0, num_points=0, num_pillars=0) or ref)
        pay = cav.process(None, POSES[3], POSES[0])
        got = val.validate(FeatureFields("3", "0", 0, seq, pay.dtype, pay.shape, pay.codec, pay.codec_params,
                                         pay.data), now_ns=0)
        assert got is not None, val.last_error
        tol = {"zlib+raw": 0.0, "fp16": 1e-3 * float(ref.abs().max()),
               "int8": float(ref.max() - ref.min()) / 255 * 0.51}[codec.replace("zlib+int8", "int8")]
        assert (got[0] - ref).abs().max().item() <= tol + 1e-7
    assert val.counter.accepted == 4 and val.counter.total == 0


@pytest.mark.parametrize("workers", [0, 2])
def test_step_by_step_fusion_is_the_same_in_any_arrival_order(setup, workers):
    """The ego node's path (set_ego / add_cav as inputs arrive, in worker threads, then finish)
    gives exactly the boxes of one fuse_frame call, whatever the arrival order, and the offline ones."""
    cfg, model = setup["cfg"], setup["model"]
    own, clean = setup["own"], setup["clean"]
    ref = fuse_frame(EgoProcessor(model, cfg), own, [("3", clean[1], None), ("7", clean[2], None)])
    ego = EgoProcessor(model, cfg, workers=workers)
    try:
        for order in (["ego", "7", "3"], ["3", "ego", "7"], ["7", "3", "ego"]):
            frame = ego.new_frame()
            for who in order:
                if who == "ego":
                    ego.set_ego(frame, own)
                else:
                    ego.add_cav(frame, who, clean[1 if who == "3" else 2], None)
            det = ego.finish(frame)
            assert det.fused_ids == ["3", "7"]
            assert np.array_equal(det.boxes, ref.boxes) and np.array_equal(det.scores, ref.scores), order
        np.testing.assert_allclose(ref.boxes, setup["offline"][0], atol=1e-4, rtol=0)
        # finish with a subset (CAVs out of range): the same as detecting with that subset only
        frame = ego.new_frame()
        ego.add_cav(frame, "3", clean[1], None)
        ego.add_cav(frame, "7", clean[2], None)
        ego.set_ego(frame, own)
        sub = ego.finish(frame, ["7"])
        alone = fuse_frame(EgoProcessor(model, cfg), own, [("7", clean[2], None)])
        assert sub.fused_ids == ["7"] and np.array_equal(sub.boxes, alone.boxes)
        assert sub.timings["prepare_ms"] > 0 and sub.timings["prepare_last_ms"] <= sub.timings["prepare_ms"]
        # the cooperation control of that frame: the same model on the ego alone, as finish with no CAV
        boxes, scores = ego.ego_only(frame)
        none = fuse_frame(EgoProcessor(model, cfg), own, [])
        assert np.array_equal(boxes, none.boxes) and np.array_equal(scores, none.scores)
        assert none.fused_ids == []
    finally:
        ego.close()


def test_step_by_step_fusion_rejects_misuse(setup):
    cfg, model = setup["cfg"], setup["model"]
    own, clean = setup["own"], setup["clean"]
    ego = EgoProcessor(model, cfg)
    frame = ego.new_frame()
    ego.add_cav(frame, "3", clean[1], None)
    with pytest.raises(RuntimeInputError, match="no ego feature"):
        ego.finish(frame)
    with pytest.raises(RuntimeInputError, match="twice"):
        ego.add_cav(frame, "3", clean[1], None)
    ego.set_ego(frame, own)
    with pytest.raises(RuntimeInputError, match="already has"):
        ego.set_ego(frame, own)
    with pytest.raises(RuntimeInputError, match="not added"):
        ego.finish(frame, ["3", "9"])
    with pytest.raises(RuntimeInputError):
        EgoProcessor(model, cfg, workers=-1)


def test_baseline_fusion_with_lcrn_equals_offline_batch(setup):
    """A fusion that does not split per CAV (AveFuse): CooperativeDetector.fuse (LCRN + fusion)
    runs at finish on the stacked agents - the same boxes as the offline batch."""
    cfg, model = _firing_detector("cpu_avefuse_lcrn")
    ego = EgoProcessor(model, cfg, workers=2)
    assert not ego.incremental
    clean = setup["clean"]
    with torch.no_grad():
        out = model.forward_features(clean, [3])
        ref_boxes, ref_scores = model.decode(out)[0]
    try:
        frame = ego.new_frame()
        ego.add_cav(frame, "7", clean[2], None)
        ego.set_ego(frame, clean[:1])
        ego.add_cav(frame, "3", clean[1], None)
        det = ego.finish(frame)
    finally:
        ego.close()
    assert det.boxes.shape == ref_boxes.shape and len(ref_boxes) > 0
    np.testing.assert_allclose(det.boxes, ref_boxes, atol=1e-4, rtol=0)
    np.testing.assert_allclose(det.scores, ref_scores, atol=1e-5, rtol=0)


def test_warm_up_leaves_results_unchanged(setup):
    cfg, model = setup["cfg"], setup["model"]
    own, clean = setup["own"], setup["clean"]
    cav = CavProcessor(model, cfg)
    before = cav.process(setup["frame"].frames[1].points, POSES[3], POSES[0]).data
    assert cav.warm_up() > 0
    assert cav.process(setup["frame"].frames[1].points, POSES[3], POSES[0]).data == before
    ego = EgoProcessor(model, cfg, workers=2)
    try:
        ref = fuse_frame(ego, own, [("3", clean[1], None), ("7", clean[2], None)])
        assert ego.warm_up(2) > 0
        det = fuse_frame(ego, own, [("3", clean[1], None), ("7", clean[2], None)])
    finally:
        ego.close()
    assert np.array_equal(det.boxes, ref.boxes) and np.array_equal(det.scores, ref.scores)
