"""Reading detection dumps back: ``v2vlc eval --dump-detections`` (a list of frames) and the
``v2vlc up --json`` summary (its ``frames``), for pictures and re-evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import ResultsFormatError

FRAME_KEYS = ("scenario", "timestamp", "pred_boxes", "pred_scores")


def read_json(path, what: str = "file", writer: str = "") -> object:
    """The JSON document in ``path``; :class:`ResultsFormatError` naming the file when it is
    missing ("no such <what> (<writer>)") or unreadable."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ResultsFormatError(f"{path}: no such {what}{f' ({writer})' if writer else ''}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultsFormatError(f"{path}: not a readable JSON file ({exc})") from None


def read_detections(path) -> list[dict]:
    """The frames of a detection dump, each with ``scenario``, ``timestamp`` (6-digit string),
    ``pred_boxes (K, 7)``, ``pred_scores (K,)`` as arrays, ``ego_id`` when recorded.
    Raises :class:`ResultsFormatError` naming the file and what is wrong."""
    path = Path(path)
    data = read_json(path, "detections file", "v2vlc eval --dump-detections or v2vlc up --json writes one")
    frames = data.get("frames") if isinstance(data, dict) else data
    if not isinstance(frames, list):
        raise ResultsFormatError(f"{path}: expected a list of frames (v2vlc eval --dump-detections) "
                                 "or an object with 'frames' (v2vlc up --json)")
    out = []
    for i, fr in enumerate(frames):
        missing = [k for k in FRAME_KEYS if not isinstance(fr, dict) or k not in fr]
        if missing:
            raise ResultsFormatError(f"{path}: frame {i} lacks {', '.join(missing)}")
        try:
            boxes = np.asarray(fr["pred_boxes"], dtype=np.float64).reshape(-1, 7)
            scores = np.asarray(fr["pred_scores"], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ResultsFormatError(f"{path}: frame {i}: pred_boxes / pred_scores malformed ({exc})") from None
        if len(boxes) != len(scores):
            raise ResultsFormatError(f"{path}: frame {i}: {len(boxes)} pred_boxes but {len(scores)} pred_scores")
        out.append({**fr, "timestamp": str(fr["timestamp"]).zfill(6), "pred_boxes": boxes, "pred_scores": scores})
    return out


def find_frame(frames: list[dict], scenario: str, timestamp: str, where: str = "detections") -> dict:
    """The dump frame of ``scenario`` at ``timestamp``; ResultsFormatError listing what the dump has."""
    for fr in frames:
        if fr["scenario"] == scenario and fr["timestamp"] == timestamp:
            return fr
    have = sorted({(f["scenario"], f["timestamp"]) for f in frames})
    raise ResultsFormatError(f"{where}: no frame {scenario} @ {timestamp} (the dump has {len(have)} frames, "
                             f"e.g. {have[:3]})")
