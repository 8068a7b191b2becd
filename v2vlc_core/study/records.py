"""The committed results of a study: one small JSON record per finished run, and its evaluations'
matched frames in a compressed .npz beside it, so intervals and paired differences between any
two runs can be recomputed later without the checkpoints (``records/runs/<run_id>.json``,
``records/matched/<run_id>.npz``, ``records/checkpoints/<run_id>.pt`` for runs others start from).

Matched frames (``eval.bootstrap.MatchedFrames``) per evaluation: each detection's score (a
sigmoid, kept as uint16 steps of 1/65535: AP from them is within 1e-5 of the exact one, measured
on the study's records) and its TP flag at every IoU threshold, the frame offsets and the GT count
per frame; plus, per test split, the frame keys (scenario/timestamp) and their scene index, which
pair two runs frame by frame. About 15 kB per evaluation of 200 frames.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from ..errors import ResultsFormatError
from ..eval.bootstrap import MatchedFrames, scene_groups

RECORD_VERSION = 1
SCORE_STEPS = 65535


def record_path(records: str | Path, run_id: str) -> Path:
    return Path(records) / "runs" / f"{run_id}.json"


def matched_path(records: str | Path, run_id: str) -> Path:
    return Path(records) / "matched" / f"{run_id}.npz"


def checkpoint_copy_path(records: str | Path, run_id: str) -> Path:
    return Path(records) / "checkpoints" / f"{run_id}.pt"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder (never half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)   # mkstemp's 0600 would make a shared record unreadable
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_record(records: str | Path, record: dict) -> Path:
    path = record_path(records, record["run_id"])
    atomic_write_bytes(path, (json.dumps(record, indent=1, sort_keys=False) + "\n").encode())
    return path


def read_record(path: str | Path) -> dict:
    """A run record, checked for the fields the report reads."""
    path = Path(path)
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ResultsFormatError(f"{path}: not a readable run record ({err})") from err
    if not isinstance(rec, dict) or rec.get("version") != RECORD_VERSION or not isinstance(rec.get("evals"), dict):
        raise ResultsFormatError(f"{path}: not a study run record of version {RECORD_VERSION}")
    for key in ("run_id", "key", "config", "scheme", "seed", "train"):
        if key not in rec:
            raise ResultsFormatError(f"{path}: run record without {key!r}")
    return rec


def read_records(records: str | Path) -> dict[str, dict]:
    """Every run record of a study folder by run id (an empty dict when there are none yet)."""
    folder = Path(records) / "runs"
    return {p.stem: read_record(p) for p in sorted(folder.glob("*.json"))} if folder.is_dir() else {}


def frame_keys(frames: list[dict]) -> list[str]:
    return [f"{f['scenario']}/{f['timestamp']}" for f in frames]


def pack_matched(matched: dict[str, MatchedFrames], split_frames: dict[str, list[dict]]) -> bytes:
    """The .npz bytes of a run's matched evaluations (tag -> MatchedFrames) and its split frame keys."""
    arrays = {}
    for tag, m in matched.items():
        arrays[f"{tag}/scores_u16"] = np.round(np.clip(m.scores, 0.0, 1.0) * SCORE_STEPS).astype(np.uint16)
        arrays[f"{tag}/tp"] = np.packbits(m.tp, axis=1)
        arrays[f"{tag}/n_det"] = np.asarray(m.tp.shape[1], dtype=np.int64)
        arrays[f"{tag}/offsets"] = m.offsets.astype(np.int64)
        arrays[f"{tag}/n_gt"] = m.n_gt.astype(np.int32)
        arrays[f"{tag}/iou"] = np.asarray(m.iou_thresholds, dtype=np.float64)
    for split, frames in split_frames.items():
        arrays[f"{split}/keys"] = np.asarray(frame_keys(frames))
        scene_of = np.zeros(len(frames), dtype=np.int32)
        for s, idx in enumerate(scene_groups(frames)):
            scene_of[idx] = s
        arrays[f"{split}/scene"] = scene_of
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


class MatchedRecord:
    """A run's matched evaluations read back: ``matched(tag)`` and ``groups(split)``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            data = self.path.read_bytes()
            self.digest = hashlib.sha256(data).hexdigest()   # identifies the content (report cache)
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                self._arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile) as err:
            raise ResultsFormatError(f"{self.path}: not a readable matched-frames file ({err})") from err

    def tags(self) -> list[str]:
        return sorted({k.rsplit("/", 1)[0] for k in self._arrays if k.endswith(("/scores", "/scores_u16"))})

    def matched(self, tag: str) -> MatchedFrames:
        a = self._arrays
        if f"{tag}/scores_u16" in a:
            scores = a[f"{tag}/scores_u16"].astype(np.float64) / SCORE_STEPS
        elif f"{tag}/scores" in a:   # the first records kept float32
            scores = a[f"{tag}/scores"].astype(np.float64)
        else:
            raise ResultsFormatError(f"{self.path}: no evaluation {tag!r}")
        n = int(a[f"{tag}/n_det"])
        tp = np.unpackbits(a[f"{tag}/tp"], axis=1, count=n).astype(bool)
        return MatchedFrames(scores=scores, tp=tp, offsets=a[f"{tag}/offsets"],
                             n_gt=a[f"{tag}/n_gt"].astype(np.int64),
                             iou_thresholds=tuple(float(x) for x in a[f"{tag}/iou"]))

    def keys(self, split: str) -> list[str]:
        return [str(k) for k in self._arrays[f"{split}/keys"]]

    def groups(self, split: str) -> list[np.ndarray]:
        scene_of = self._arrays[f"{split}/scene"]
        return [np.flatnonzero(scene_of == s) for s in range(int(scene_of.max()) + 1)] if scene_of.size else []
