"""Cooperative samples for intermediate fusion: one item per (scenario, timestamp).

Each item is the ego plus up to `max_cav - 1` CAVs within the communication range, every CAV's
points already projected into the ego LiDAR frame (the paper's V2V metadata sharing), and the
ground truth in the ego frame. `Collate` turns items into the batch dict of the detector
(pillarisation happens there, in DataLoader workers when `num_workers > 0`).
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import torch

from ..config import ExperimentConfig
from ..errors import SceneFormatError
from ..geometry.boxes import range_mask
from ..scenes.cooperative import build_cooperative_frame
from ..scenes.opv2v import open_scenes
from .batch import make_batch


def _centres_in_range(boxes: np.ndarray, lidar_range) -> np.ndarray:
    x0, y0, _, x1, y1, _ = lidar_range
    return (boxes[:, 0] >= x0) & (boxes[:, 0] < x1) & (boxes[:, 1] >= y0) & (boxes[:, 1] < y1)


class CoopDataset(torch.utils.data.Dataset):
    """Cooperative frames of one split folder (OPV2V layout).

    train=True: ground truth is every box whose centre lies in the pillar range (what the head can
    learn); train=False: the evaluation protocol's ground truth, boxes fully inside
    `data.eval_range`. `cache=True` keeps the decoded frames in memory (PCD parsing dominates).
    """

    def __init__(self, root: str | Path, cfg: ExperimentConfig, train: bool, max_frames: int = 0,
                 cache: bool = True):
        self.root = Path(root)
        self.cfg = cfg
        self.train = train
        self.scenarios = open_scenes(self.root)   # a split folder, or one scenario folder
        if not self.scenarios:
            raise SceneFormatError(f"{self.root}: no scenario folders found (expected the OPV2V layout "
                                   "<split>/<scenario>/<cav_id>/<ts>.pcd|yaml)")
        self.index = [(s, ts) for s in self.scenarios for ts in s.timestamps]
        if max_frames and max_frames < len(self.index):
            # Evenly spaced subset: covers every scenario instead of the first few.
            picks = np.linspace(0, len(self.index) - 1, max_frames).round().astype(int)
            self.index = [self.index[i] for i in picks]
        self._cache: dict[int, dict] = {} if cache else None

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        if self._cache is not None and i in self._cache:
            return self._cache[i]
        scenario, ts = self.index[i]
        frame = build_cooperative_frame(scenario, ts, max_cav=self.cfg.data.max_cav,
                                        comm_range=self.cfg.data.comm_range)
        gt = np.asarray(frame.gt_boxes, dtype=np.float32).reshape(-1, 7)
        if self.train:
            gt = gt[_centres_in_range(gt, self.cfg.pillars.lidar_range)]
        else:
            gt = gt[range_mask(gt, self.cfg.data.eval_range, SceneFormatError)]
        item = {
            "points": [np.asarray(p, dtype=np.float32) for p in frame.points_ego],
            "gt_boxes": gt,
            "meta": {"scenario": scenario.name, "timestamp": ts, "ego_id": frame.ego_id,
                     "cav_ids": list(frame.cav_ids)},
        }
        if self._cache is not None:
            self._cache[i] = item
        return item


class Collate:
    """Picklable collate function (DataLoader workers) binding the config and the mode."""

    def __init__(self, cfg: ExperimentConfig, train: bool, seed: int = 0):
        self.cfg, self.train, self.seed = cfg, train, seed

    def __call__(self, items: list[dict]) -> dict:
        # Pillar subsampling (only when a scan exceeds max_pillars) is seeded by the frames.
        rng = np.random.default_rng([self.seed] + [zlib.crc32(f"{it['meta']['scenario']}/{it['meta']['timestamp']}".encode())
                                                    for it in items])
        batch = make_batch([it["points"] for it in items], [it["gt_boxes"] for it in items], self.cfg,
                           train=self.train, rng=rng if self.train else None)
        batch["meta"] = [it["meta"] for it in items]
        return batch
