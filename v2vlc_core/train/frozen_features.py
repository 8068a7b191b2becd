"""Training on a frozen encoder: the shared features of every training frame are computed once.

With ``train.freeze_encoder`` the encoder (pillar VFE, scatter, BEV backbone, shrink header) of
``train.init_from`` stays fixed, so each frame's clean shared features are the same in every
epoch. They are encoded once, kept in memory (about 0.3 MB per agent at CPU scale), and every
epoch only the channel, repair, fusion and head run - about 4x (V2VAM) to 14x (No Fusion head)
less time per step on this CPU than encoding the points again (measured; README, study v2).

A frame is encoded alone, so when a scan has more pillars than ``pillars.max_pillars_train``
the random subset is drawn from a generator seeded by the config's seed and that frame only
(``data.dataset.Collate``): the same subset in every epoch, as in the full path.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from pathlib import Path

import torch
from tqdm import tqdm

from ..data.batch import pad_gt_boxes
from ..data.dataset import Collate


class FrozenFeatures:
    """Clean shared features (A_i, C, H, W) and ground truth (M_i, 7) of each training frame."""

    def __init__(self, features: list[torch.Tensor], gt_boxes: list[torch.Tensor]):
        if len(features) != len(gt_boxes):
            raise ValueError(f"FrozenFeatures: {len(features)} feature maps but {len(gt_boxes)} GT arrays")
        self.features = features
        self.gt_boxes = gt_boxes

    def __len__(self) -> int:
        return len(self.features)

    @classmethod
    @torch.no_grad()
    def encode(cls, model, dataset, device, progress: bool = True) -> FrozenFeatures:
        """Encode every frame of ``dataset`` (a training CoopDataset) with ``model``'s encoder."""
        was_training = model.training
        model.eval()
        collate = Collate(model.cfg, train=True, seed=model.cfg.train.seed)
        features, gts = [], []
        for i in tqdm(range(len(dataset)), desc="encoding training frames", unit="frame", disable=not progress,
                      leave=False):
            batch = collate([dataset[i]])
            features.append(model.encode_batch(batch).to(device))
            gts.append(batch["gt_boxes"][0][batch["gt_mask"][0]])
        model.train(was_training)
        return cls(features, gts)

    @classmethod
    def cached(cls, model, dataset, device, cache_dir: str | Path, progress: bool = True) -> FrozenFeatures:
        """:meth:`encode`, kept on disk in ``cache_dir`` (``train.feature_cache``) under a key of the
        encoder's weights, the pillar settings, the seed (the pillar subset) and the frames, so the
        runs of a study that share a frozen encoder encode the training split once. A file that
        does not load or does not fit is encoded again."""
        path = Path(cache_dir) / f"{encoder_key(model, dataset)}.pt"
        if path.is_file():
            try:
                state = torch.load(path, map_location=device, weights_only=True)
                if len(state["features"]) == len(dataset):
                    return cls(state["features"], state["gt_boxes"])
            except (OSError, RuntimeError, KeyError, EOFError, pickle.UnpicklingError):
                pass
        out = cls.encode(model, dataset, device, progress)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        torch.save({"features": out.features, "gt_boxes": out.gt_boxes}, tmp)
        os.replace(tmp, path)
        return out

    def epoch(self, batch_size: int, generator: torch.Generator) -> CachedEpoch:
        """One shuffled pass (``generator`` draws the order, as the DataLoader's shuffle does)."""
        order = torch.randperm(len(self), generator=generator).tolist()
        return CachedEpoch(self, [order[i:i + batch_size] for i in range(0, len(order), batch_size)])

    def batch(self, frames: list[int]) -> dict:
        """The training batch of some frames: ``clean`` (A, C, H, W), ``record_len``, padded GT."""
        return {"clean": torch.cat([self.features[i] for i in frames]),
                "record_len": torch.tensor([self.features[i].shape[0] for i in frames], dtype=torch.long),
                **pad_gt_boxes([self.gt_boxes[i].numpy() for i in frames])}


def encoder_digest(model) -> str:
    """sha1 of the encoder's weights and buffers: equal for every run on one frozen encoder."""
    h = hashlib.sha1()
    for module in model.encoder_modules():
        for name, t in sorted(module.state_dict().items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def encoder_key(model, dataset) -> str:
    """What the cached features of a training split depend on, hashed: the encoder's weights and
    buffers, the pillar settings, the seed of the pillar subset, and the frames (root and index)."""
    h = hashlib.sha1(encoder_digest(model).encode())
    h.update(json.dumps([model.cfg.to_dict()["pillars"], model.cfg.to_dict()["data"], model.cfg.train.seed,
                         str(Path(dataset.root).resolve()), [[s.name, ts] for s, ts in dataset.index]],
                        sort_keys=True).encode())
    return h.hexdigest()[:24]


class CachedEpoch:
    """An epoch's batches over a FrozenFeatures (sized, so progress bars know the total)."""

    def __init__(self, cache: FrozenFeatures, batches: list[list[int]]):
        self.cache, self.batches = cache, batches

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self):
        return (self.cache.batch(b) for b in self.batches)
