"""Ego side of the runtime: gather CAV features per scan, fuse, detect.

:class:`FrameGatherer` is pure bookkeeping (no threads, no clock: every call passes ``now_s``,
any monotonic seconds). :class:`EgoProcessor` is the model part: own feature, then LCRN repair,
fusion, head and decode as offline evaluation runs them - step by step as inputs arrive
(:class:`FrameFusion`: V2VAM's intra attention once the own feature is there, each CAV's repair
and inter attention once its feature is, in worker threads), so that only the sum, F, head and
decode wait for the last CAV.

Typical ego node loop::

    gather = FrameGatherer(expected_cavs=["2", "5"], deadline_s=0.08, strict=False)
    ego = EgoProcessor(model, cfg, cav_order=["2", "5"], workers=2)
    frames = {}                                   # stamp -> FrameFusion
    # own scan at stamp S (integer ns):
    feat = ego.own_feature(points, ego_pose6)
    if gather.add_ego(S, now_s=clock(), item=feat):
        ego.set_ego(frames.setdefault(S, ego.new_frame()), feat)
    # validated CAV feature (validate.FeatureValidator) for stamp S:
    if gather.add_cav(S, sender, feature, mask, now_s=clock()) == "ok":
        ego.add_cav(frames.setdefault(S, ego.new_frame()), sender, feature, mask)
    # on every callback and on a timer:
    for fr in gather.pop_ready(now_s=clock()):
        det = ego.finish(frames.pop(fr.stamp_ns), fr.fused_ids)   # publish det.boxes / det.scores

:class:`runtime.session.EgoSession` runs this loop for the ego node (range rule, staging cache,
result records).

Agent order (bit-identity with offline): ``build_cooperative_frame`` stacks the ego first, then
the in-range CAVs in the scenario's CAV order (vehicles by ascending id, road-side units last);
:func:`sort_cav_ids` reproduces it for id strings and is the default of both classes.

Erasures: elements whose bytes were lost (``valid_mask`` False) are set to 0 before LCRN (and, with
``lcrn.known_erasures``, given to it as known erasures). This goes beyond the paper, whose
channel replaces values, the receiver not knowing where.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import torch

from ..scenes.opv2v import _cav_sort_key  # the scene reader's CAV order, reused on purpose
from .cav import RuntimeInputError, scan_feature, warm_up_scan


def sort_cav_ids(ids) -> list[str]:
    """CAV ids (strings or ints) in the offline stacking order -> list of strings.

    Numeric ids follow ``Scenario.cav_ids`` (vehicles ascending, negative road-side units last);
    non-numeric ids come after them, sorted as strings.
    """
    def key(i):
        s = str(i)
        try:
            return (0, _cav_sort_key(int(s)), "")
        except ValueError:
            return (1, (False, 0), s)
    return [str(i) for i in sorted(ids, key=key)]


# ---------------------------------------------------------------------------------- gathering
@dataclass
class ReadyFrame:
    """A frame handed to fusion.

    stamp_ns: scan stamp; ego: the item given to :meth:`FrameGatherer.add_ego` (e.g. the ego
    feature); cavs: ``[(id, feature, valid_mask)]`` of the present CAVs in the expected order;
    fused_ids / missing_ids: present / absent expected CAV ids; reason: ``"complete"``,
    ``"deadline"`` (non-strict), ``"give_up"`` (strict) or ``"evicted"`` (memory bound);
    wait_s: ``now - ego arrival`` when it became ready.
    """

    stamp_ns: int
    ego: object
    cavs: list
    fused_ids: list
    missing_ids: list
    reason: str
    wait_s: float


@dataclass
class _Pending:
    ego_arrival: float | None = None
    first_arrival: float = 0.0
    ego: object = None
    expected: list | None = None
    cavs: dict = field(default_factory=dict)


class FrameGatherer:
    """Collect accepted CAV features keyed by the scan stamp (integer ns, exact match).

    Args:
        expected_cavs: CAV ids the ego waits for (their order is the fusion order; default
            order :func:`sort_cav_ids` is applied when ``sort=True``).
        deadline_s: non-strict mode: a frame is ready when all expected CAVs are present or
            ``deadline_s`` has passed since the ego's own scan arrived.
        strict: wait for all expected CAVs; give up only after ``give_up_s`` (None: never,
            except the memory bound below).
        give_up_s: strict mode's timeout since the ego's scan arrived.
        max_pending: most frames held. Beyond it one is evicted: an ego-less frame if there is
            one (dropped), else the oldest stamp, emitted as ``"evicted"`` (a result per scan).
        orphan_s: a frame whose ego scan has not arrived this long after its first CAV feature
            is closed as ego-less (``dropped_no_ego``); its CAV features are parked (at most
            ``max_pending`` parked frames) in case the ego scan still comes.
            Fair to every sender: at either bound the frame evicted is the oldest one holding a
            feature of the sender holding the most (a sender flooding stamps pushes out its own
            features, not the others'); features lost so are counted per sender
            (``dropped/<id>`` in :attr:`stats`).
        sort: order ``expected_cavs`` with :func:`sort_cav_ids` (offline order).

    Frames are independent: :meth:`pop_ready` returns every ready frame, oldest stamp first.
    The ego's own scan is never refused as late (a result for every scan): an ego scan for a
    stamp closed ego-less (orphan timeout or memory bound) reopens it with the parked CAV
    features still held (or none) - counted as ``reopened`` - and then waits as usual; only a
    second ego scan for the same stamp is refused (``duplicate``). A CAV feature for a stamp
    already emitted or dropped is refused (``"late"``); the last ``closed_memory`` closed stamps
    are remembered, and below them every stamp at or under the newest forgotten emitted one
    counts as late for CAV features. Counters are in :attr:`stats`.
    """

    def __init__(self, expected_cavs, deadline_s: float, strict: bool = False, give_up_s: float | None = None,
                 max_pending: int = 16, orphan_s: float = 2.0, sort: bool = True, closed_memory: int = 256):
        ids = [str(i) for i in expected_cavs]
        if len(set(ids)) != len(ids):
            raise RuntimeInputError(f"FrameGatherer: expected_cavs has duplicates: {ids}")
        if deadline_s < 0 or (give_up_s is not None and give_up_s < 0) or max_pending < 1:
            raise RuntimeInputError("FrameGatherer: deadline_s / give_up_s must be >= 0 and max_pending >= 1")
        self.expected = sort_cav_ids(ids) if sort else ids
        self.sort = sort
        self.deadline_s = float(deadline_s)
        self.strict = bool(strict)
        self.give_up_s = None if give_up_s is None else float(give_up_s)
        self.max_pending = int(max_pending)
        self.orphan_s = float(orphan_s)
        self._pending: dict[int, _Pending] = {}
        self._closed: dict[int, bool] = {}  # emitted/dropped stamps (insertion order) -> had ego scan
        self._closed_memory = int(closed_memory)
        self._floor: int | None = None  # every stamp <= floor counts as closed
        self._evicted: list[ReadyFrame] = []
        # CAV features of frames closed ego-less, kept for a late ego scan (insertion order, bounded)
        self._parked: dict[int, dict] = {}
        self.stats = {"frames_ready": 0, "complete": 0, "deadline": 0, "give_up": 0, "evicted": 0,
                      "dropped_no_ego": 0, "reopened": 0, "late": 0, "duplicate": 0, "unexpected": 0}

    # -- bookkeeping ---------------------------------------------------------------------
    def _is_closed(self, stamp: int) -> bool:
        return stamp in self._closed or (self._floor is not None and stamp <= self._floor)

    def _close(self, stamp: int) -> None:
        fr = self._pending.pop(stamp, None)
        self._closed[stamp] = fr is not None and fr.ego_arrival is not None
        if fr is not None and fr.ego_arrival is None and fr.cavs:
            self._parked[stamp] = fr.cavs
            while len(self._parked) > self.max_pending:
                victim = _fair_victim([(i, s, cavs) for i, (s, cavs) in enumerate(self._parked.items())])
                for cid in self._parked.pop(victim):
                    self._count_drop(cid)

    def _count_drop(self, cid: str) -> None:
        """A CAV's feature lost to the memory bound, counted per (validated, expected) sender."""
        key = f"dropped/{cid}"
        self.stats[key] = self.stats.get(key, 0) + 1
        while len(self._closed) > self._closed_memory:
            old = next(iter(self._closed))
            had_ego = self._closed.pop(old)
            # only a forgotten frame that had the ego's scan raises the floor: a bogus stamp of an
            # ego-less frame must never make the following real frames look late
            if had_ego:
                self._floor = old if self._floor is None else max(self._floor, old)

    def _frame(self, stamp: int, now_s: float) -> _Pending:
        fr = self._pending.get(stamp)
        if fr is None:
            fr = self._pending[stamp] = _Pending(first_arrival=float(now_s))
        return fr

    def _bound(self, now_s: float) -> None:
        # called once the new entry is filled in, so a just-added ego scan is never taken for
        # an ego-less frame
        while len(self._pending) > self.max_pending:
            self._evict_oldest(now_s)

    def _evict_oldest(self, now_s: float) -> None:
        # ego-less frames go first (fairly: the oldest one holding a feature of the sender that
        # holds the most of them, so a flooding sender pushes out its own), then the oldest stamp
        # with an ego scan
        orphans = [(fr.first_arrival, s, fr.cavs) for s, fr in self._pending.items() if fr.ego_arrival is None]
        stamp = _fair_victim(orphans) if orphans else min(self._pending)
        fr = self._pending[stamp]
        if fr.ego_arrival is not None:
            self._evicted.append(self._make_ready(stamp, fr, "evicted", now_s))
        else:
            self.stats["dropped_no_ego"] += 1
        self._close(stamp)

    def _expected_of(self, fr: _Pending) -> list:
        return fr.expected if fr.expected is not None else self.expected

    def _make_ready(self, stamp: int, fr: _Pending, reason: str, now_s: float) -> ReadyFrame:
        exp = self._expected_of(fr)
        present = [c for c in exp if c in fr.cavs]
        self.stats["frames_ready"] += 1
        self.stats[reason] += 1
        return ReadyFrame(stamp_ns=stamp, ego=fr.ego, cavs=[(c, *fr.cavs[c]) for c in present],
                          fused_ids=present, missing_ids=[c for c in exp if c not in fr.cavs],
                          reason=reason, wait_s=float(now_s) - (fr.ego_arrival or float(now_s)))

    # -- public API ----------------------------------------------------------------------
    def add_ego(self, stamp_ns: int, now_s: float, item=None, expected=None) -> bool:
        """The ego's own scan for ``stamp_ns`` arrived at ``now_s``; ``item`` is carried to the
        :class:`ReadyFrame` (e.g. the ego feature). ``expected`` overrides the expected CAVs for
        this frame only (a subset of ``expected_cavs``, e.g. the CAVs in range now). False only
        if this stamp's ego scan was already added (pending or emitted); a stamp closed without
        its ego scan is reopened with its parked CAV features (see the class)."""
        stamp = int(stamp_ns)
        if self._closed.get(stamp):
            self.stats["duplicate"] += 1
            return False
        if self._is_closed(stamp):
            # closed ego-less (or forgotten below the floor): reopen, never refuse the ego's scan
            self._closed.pop(stamp, None)
            self.stats["reopened"] += 1
            fr = self._frame(stamp, now_s)
            fr.cavs.update(self._parked.pop(stamp, {}))
        else:
            fr = self._frame(stamp, now_s)
        if fr.ego_arrival is not None:
            self.stats["duplicate"] += 1
            return False
        fr.ego_arrival, fr.ego = float(now_s), item
        if expected is not None:
            ids = [str(i) for i in expected]
            extra = sorted(set(ids) - set(self.expected))
            if extra:
                raise RuntimeInputError(f"FrameGatherer.add_ego: per-frame expected {extra} not in "
                                        f"expected_cavs {self.expected}")
            fr.expected = sort_cav_ids(ids) if self.sort else ids
        self._bound(now_s)
        return True

    def add_cav(self, stamp_ns: int, cav_id, feature, valid_mask=None, now_s: float = 0.0) -> str:
        """A validated CAV feature for ``stamp_ns``. Returns ``"ok"``, ``"late"`` (frame already
        emitted or dropped), ``"duplicate"`` (this CAV already delivered this stamp; the first
        copy is kept), ``"unexpected"`` (not an expected CAV of the frame) or ``"dropped"`` (a new
        ego-less frame that the memory bound evicted at once)."""
        stamp, cid = int(stamp_ns), str(cav_id)
        if self._is_closed(stamp):
            self.stats["late"] += 1
            return "late"
        fr = self._pending.get(stamp)
        if cid not in (self._expected_of(fr) if fr is not None else self.expected):
            self.stats["unexpected"] += 1
            return "unexpected"
        fr = self._frame(stamp, now_s)
        if cid in fr.cavs:
            self.stats["duplicate"] += 1
            return "duplicate"
        fr.cavs[cid] = (feature, valid_mask)
        self._bound(now_s)
        return "ok" if stamp in self._pending else "dropped"

    def is_ready(self, stamp_ns: int, now_s: float) -> str | None:
        """The reason the frame would be emitted now (see :class:`ReadyFrame`), or None."""
        fr = self._pending.get(int(stamp_ns))
        if fr is None or fr.ego_arrival is None:
            return None
        if all(c in fr.cavs for c in self._expected_of(fr)):
            return "complete"
        if self.strict:
            if self.give_up_s is not None and float(now_s) >= fr.ego_arrival + self.give_up_s:
                return "give_up"
            return None
        return "deadline" if float(now_s) >= fr.ego_arrival + self.deadline_s else None

    def pop_ready(self, now_s: float) -> list[ReadyFrame]:
        """Every frame ready at ``now_s`` (plus frames evicted since the last call), oldest
        stamp first; they leave the gatherer. Also drops ego-less frames older than ``orphan_s``."""
        out, self._evicted = self._evicted, []
        for stamp in sorted(self._pending):
            fr = self._pending[stamp]
            reason = self.is_ready(stamp, now_s)
            if reason is not None:
                out.append(self._make_ready(stamp, fr, reason, now_s))
                self._close(stamp)
            elif fr.ego_arrival is None and float(now_s) >= fr.first_arrival + self.orphan_s:
                self.stats["dropped_no_ego"] += 1
                self._close(stamp)
        out.sort(key=lambda r: r.stamp_ns)
        return out

    def next_due(self) -> float | None:
        """The earliest time (``now_s`` clock) at which a held frame becomes ready or is dropped
        by time alone (deadline, give-up, orphan timeout); None when nothing is waiting on the
        clock. The node arms its one timer for it instead of polling."""
        due = []
        for fr in self._pending.values():
            if fr.ego_arrival is None:
                due.append(fr.first_arrival + self.orphan_s)
            elif not self.strict:
                due.append(fr.ego_arrival + self.deadline_s)
            elif self.give_up_s is not None:
                due.append(fr.ego_arrival + self.give_up_s)
        return min(due) if due else None

    @property
    def pending(self) -> list[int]:
        """Stamps currently held (sorted)."""
        return sorted(self._pending)


def _fair_victim(frames) -> int:
    """The stamp to evict of ``frames`` ``[(age key, stamp, {cav id: ...})]``: the oldest (least
    age key) of those holding a feature of a sender that holds the most features among them."""
    held: dict[str, int] = {}
    for _, _, cavs in frames:
        for c in cavs:
            held[c] = held.get(c, 0) + 1
    top = max(held.values(), default=0)
    return min((k, s) for k, s, cavs in frames if not cavs or any(held[c] == top for c in cavs))[1]


# ---------------------------------------------------------------------------------- detection
@dataclass
class Detections:
    """One frame's result: boxes (K, 7) float32 in the ego LiDAR frame, scores (K,) float32
    (best first), fused_ids (CAV ids fused, in stacking order), timings in ms (see
    :meth:`EgoProcessor.finish`)."""

    boxes: np.ndarray
    scores: np.ndarray
    fused_ids: list
    timings: dict


@dataclass
class _CavPart:
    received: torch.Tensor | None = None    # (C, H, W) as received, erasures 0 (fused at finish: baselines)
    erased: torch.Tensor | None = None      # (C, H, W) bool: its known erasures, or None
    repaired: torch.Tensor | None = None    # (1, C, H, W) after LCRN (the received feature without it)
    log_scale: torch.Tensor | None = None   # (1, 1, H, W) LCRN log-scale, or None
    term: torch.Tensor | None = None        # V2VAM's A_inter term of this CAV
    claimed: bool = False                   # the term's computation has been taken by a task
    repair_ms: float = 0.0
    attend_ms: float = 0.0
    seq: int = 0                            # order of arrival in the frame


@dataclass
class FrameFusion:
    """One frame's fusion in progress (:meth:`EgoProcessor.new_frame`): the ego feature, V2VAM's
    A_intra of it (``context``), and per CAV id its repaired feature, log-scale and A_inter
    term. The work runs as inputs arrive (in the processor's worker threads when it has them),
    so :meth:`EgoProcessor.finish` only sums the terms and runs F + head + decode. A fusion that
    cannot be split per CAV (the baselines) runs nothing early: ``finish`` gives the stacked
    agents to ``CooperativeDetector.fuse`` (LCRN + fusion), as offline evaluation does."""

    ego: torch.Tensor | None = None
    context: torch.Tensor | None = None
    cavs: dict = field(default_factory=dict)
    ego_ms: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    tasks: list = field(default_factory=list, repr=False)


class EgoProcessor:
    """The ego node's computation (model in eval mode).

    Args:
        model: ``CooperativeDetector`` (switched to eval mode).
        cfg: its ``ExperimentConfig``.
        cav_order: ids fixing the stacking order of the CAVs in :meth:`finish` (pass the
            gatherer's ``expected`` list); None uses :func:`sort_cav_ids`. Ids not in it go last
            in :func:`sort_cav_ids` order.
        workers: threads for the early fusion steps of :meth:`set_ego` / :meth:`add_cav` (each
            CAV's repair + attention, the ego's intra attention run side by side: CAV features
            arrive together, and one thread would do them one after the other). 0: every step
            runs in the caller. Results do not depend on it (each step is the same computation;
            :meth:`finish` sums in the stacking order).
    """

    def __init__(self, model, cfg, cav_order=None, workers: int = 0):
        self.model = model.eval()
        self.cfg = cfg
        self.shape = tuple(int(s) for s in cfg.feature_shape)
        self.cav_order = None if cav_order is None else [str(i) for i in cav_order]
        # V2VAM splits into per-CAV terms (models.fusion.v2vam.V2VAM.cav_term); the baselines do not
        self.incremental = all(hasattr(model.fusion, m) for m in ("ego_context", "cav_term", "combine"))
        if workers < 0:
            raise RuntimeInputError(f"EgoProcessor: workers must be >= 0, got {workers}")
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="fusion") if workers else None

    def warm_up(self, n_cavs: int = 1) -> float:
        """One synthetic frame (own feature of a synthetic scan, ``n_cavs`` copies of it as CAV
        features) through every step, in the workers too: the first call of each convolution
        builds its kernels, which would otherwise land on the first real frame. Returns seconds."""
        t0 = time.perf_counter()
        own = self.own_feature(warm_up_scan(self.cfg))
        frame = self.new_frame()
        self.set_ego(frame, own)
        for i in range(max(0, int(n_cavs))):
            self.add_cav(frame, f"warm_up_{i}", own[0], None)
        self.finish(frame)
        return time.perf_counter() - t0

    def close(self) -> None:
        """Stop the worker threads (pending steps are finished first)."""
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None

    def own_feature(self, points_sensor, ego_pose6=None, timings: dict | None = None) -> torch.Tensor:
        """The ego's own feature (1, C, H, W): own-car points removed, own frame, never corrupted.

        With ``ego_pose6`` the points go through the ego->ego transform that offline evaluation
        applies (``x1_to_x2(pose, pose)``, identity up to float64 round-off), which makes the
        feature bit-identical to offline; without it the points are used as they are. The same
        steps as a CAV's feature (``cav.scan_feature``; ``timings`` as there).
        """
        return scan_feature(self.model, self.cfg, points_sensor, ego_pose6, ego_pose6, timings)

    def _order(self, ids: list[str]) -> list[str]:
        if self.cav_order is None:
            return sort_cav_ids(ids)
        known = [i for i in self.cav_order if i in ids]
        return known + sort_cav_ids([i for i in ids if i not in self.cav_order])

    def _check(self, t, what: str, ndim: int) -> torch.Tensor:
        if not isinstance(t, torch.Tensor):
            t = torch.as_tensor(np.asarray(t))
        want = ((1,) + self.shape) if ndim == 4 else self.shape
        if tuple(t.shape) != want:
            raise RuntimeInputError(f"EgoProcessor: {what} has shape {tuple(t.shape)}, expected {want}")
        return t.to(dtype=torch.float32)

    def _checked_cav(self, cid: str, feat, mask) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(feature with its erasures set to 0, erased mask (C, H, W) or None)."""
        dev = self.model.anchors.device
        feat = self._check(feat, f"feature of CAV {cid!r}", 3).to(dev)
        erased = None
        if mask is not None:
            mask = torch.as_tensor(mask, dtype=torch.bool, device=dev)
            if tuple(mask.shape) != self.shape:
                raise RuntimeInputError(f"EgoProcessor: mask of CAV {cid!r} has shape "
                                        f"{tuple(mask.shape)}, expected {self.shape}")
            feat = torch.where(mask, feat, torch.zeros((), dtype=feat.dtype, device=dev))  # erasures -> 0
            erased = ~mask
        return feat, erased

    # -- one frame, step by step (the ego node: each step as soon as its input arrives) ------
    def new_frame(self) -> FrameFusion:
        """An empty :class:`FrameFusion`; feed it with :meth:`set_ego` / :meth:`add_cav` in any order."""
        return FrameFusion()

    def _submit(self, frame: FrameFusion, fn, *args) -> None:
        if self.pool is None:
            fn(*args)
        else:
            frame.tasks.append(self.pool.submit(fn, *args))

    def set_ego(self, frame: FrameFusion, ego_feature) -> None:
        """The ego's own feature (1, C, H, W) (or (C, H, W)) of the frame: A_intra (V2VAM) and
        the A_inter terms of the CAVs repaired before it, now or in a worker."""
        ego = ego_feature if (isinstance(ego_feature, torch.Tensor) and ego_feature.dim() == 4) \
            else torch.as_tensor(ego_feature).unsqueeze(0)
        ego = self._check(ego, "ego_feature", 4).to(self.model.anchors.device)
        with frame.lock:
            if frame.ego is not None:
                raise RuntimeInputError("EgoProcessor.set_ego: the frame already has its ego feature")
            frame.ego = ego
        if self.incremental:
            self._submit(frame, self._ego_step, frame)

    def add_cav(self, frame: FrameFusion, cav_id, feature, valid_mask=None) -> None:
        """A CAV's received feature (C, H, W) (``valid_mask`` False = erased bytes, set to 0):
        its LCRN repair, and its A_inter term once the ego feature is there (V2VAM), now or in
        a worker; a baseline fusion keeps it for :meth:`finish`."""
        cid = str(cav_id)
        feat, erased = self._checked_cav(cid, feature, valid_mask)
        with frame.lock:
            if cid in frame.cavs:
                raise RuntimeInputError(f"EgoProcessor: CAV {cid!r} given twice")
            part = frame.cavs[cid] = _CavPart(seq=len(frame.cavs), erased=erased)
        if self.incremental:
            self._submit(frame, self._cav_step, frame, part, feat, erased)
        else:   # CooperativeDetector.fuse repairs and fuses the stacked agents at finish
            part.received = feat

    @torch.no_grad()
    def _ego_step(self, frame: FrameFusion) -> None:
        t0 = time.perf_counter()
        frame.context = self.model.fusion.ego_context(frame.ego)
        frame.ego_ms = (time.perf_counter() - t0) * 1e3
        with frame.lock:   # the CAVs repaired before the ego came: their terms are ours to do
            todo = [p for p in frame.cavs.values() if p.repaired is not None and not p.claimed]
            for p in todo:
                p.claimed = True
        for p in todo:
            self._attend(frame, p)

    @torch.no_grad()
    def _cav_step(self, frame: FrameFusion, part: _CavPart, feat: torch.Tensor, erased: torch.Tensor | None) -> None:
        t0 = time.perf_counter()
        repaired, log_scale = self.model.repair(feat.unsqueeze(0), None if erased is None else erased.unsqueeze(0))
        part.repair_ms = (time.perf_counter() - t0) * 1e3
        with frame.lock:   # the repair and the ego's presence are judged under one lock: one owner
            part.repaired, part.log_scale = repaired, log_scale
            mine = frame.ego is not None and not part.claimed
            part.claimed = part.claimed or mine
        if mine:
            self._attend(frame, part)

    @torch.no_grad()
    def _attend(self, frame: FrameFusion, part: _CavPart) -> None:
        t0 = time.perf_counter()
        part.term = self.model.fusion.cav_term(frame.ego, part.repaired, self.model.fusion_uncertainty(part.log_scale))
        part.attend_ms = (time.perf_counter() - t0) * 1e3

    @torch.no_grad()
    def finish(self, frame: FrameFusion, cav_ids=None) -> Detections:
        """Fuse the frame's ego with the CAVs ``cav_ids`` (default: all added; stacked in the
        deterministic order), then head + decode; first waits for the frame's early steps.
        Timings: ``intra_ms`` (the ego's early step), ``prepare_wait_ms`` (the wait for the early
        steps), ``prepare_ms`` (repair + attention of those CAVs, whenever it ran),
        ``prepare_last_ms`` (that of the last one added), ``fuse_ms`` (the sum and F; for a
        baseline fusion LCRN + fusion), ``head_ms``, ``decode_ms``."""
        if frame.ego is None:
            raise RuntimeInputError("EgoProcessor.finish: the frame has no ego feature")
        ids = list(frame.cavs) if cav_ids is None else [str(c) for c in cav_ids]
        unknown = [c for c in ids if c not in frame.cavs]
        if unknown:
            raise RuntimeInputError(f"EgoProcessor.finish: CAVs {unknown} were not added to the frame")
        order = self._order(ids)
        parts = [frame.cavs[c] for c in order]
        t_wait = time.perf_counter()
        for task in frame.tasks:
            task.result()   # re-raises a failed step
        t0 = time.perf_counter()
        if self.incremental:
            fused, keep = self._combine(frame, parts)
        else:
            fused, keep = self._fuse_stacked(frame, parts)
        order = [c for c, k in zip(order, keep) if k]
        parts = [p for p, k in zip(parts, keep) if k]
        t1 = time.perf_counter()
        cls, reg = self.model.head(fused)
        t2 = time.perf_counter()
        boxes, scores = self.model.decode({"cls": cls, "reg": reg})[0]
        t3 = time.perf_counter()
        last = max(parts, key=lambda p: p.seq, default=None)
        return Detections(boxes=boxes, scores=scores, fused_ids=order,
                          timings={"intra_ms": frame.ego_ms, "prepare_wait_ms": (t0 - t_wait) * 1e3,
                                   "prepare_ms": sum(p.repair_ms + p.attend_ms for p in parts),
                                   "prepare_last_ms": 0.0 if last is None else last.repair_ms + last.attend_ms,
                                   "fuse_ms": (t1 - t0) * 1e3, "head_ms": (t2 - t1) * 1e3,
                                   "decode_ms": (t3 - t2) * 1e3})

    def _combine(self, frame: FrameFusion, parts: list) -> tuple[torch.Tensor, list]:
        """V2VAM: the prepared A_inter terms of the usable CAVs summed, then F -> (fused, keep)."""
        keep = [True] * len(parts)
        clean = None
        if parts and parts[0].log_scale is not None:   # CAVs the repair finds almost all lost: not fused
            log_scale = torch.cat([p.log_scale for p in parts], 0)
            keep = self.model.usable_cavs(log_scale).tolist()
            if self.model.cfg.fusion.clean_norm:
                clean = self.model.clean_frames(torch.tensor([1 + len(parts)]), log_scale, self._cav_erasures(parts))
        a_inter = torch.zeros_like(frame.ego)
        for part, k in zip(parts, keep):   # stacking order: the same sum as V2VAM.forward's index_add
            if k:
                a_inter = a_inter + part.term
        return self.model.fusion.combine(frame.context, a_inter, clean), keep

    @staticmethod
    def _cav_erasures(parts: list) -> torch.Tensor | None:
        """(N, C, H, W) the known erasures of the parts' CAVs (none where a part has none), or
        None when no part has any."""
        known = [p.erased for p in parts if p.erased is not None]
        if not known:
            return None
        none = torch.zeros_like(known[0])
        return torch.stack([none if p.erased is None else p.erased for p in parts])

    def _fuse_stacked(self, frame: FrameFusion, parts: list) -> tuple[torch.Tensor, list]:
        """A baseline fusion: ``CooperativeDetector.fuse`` on the ego and the received CAV
        features stacked (LCRN, the usable-CAV rule, fusion) -> (fused, keep)."""
        stacked = torch.cat([frame.ego] + [p.received.unsqueeze(0) for p in parts], dim=0)
        erased = self._cav_erasures(parts)
        if erased is not None:   # the ego's row: nothing erased
            erased = torch.cat([torch.zeros_like(erased[:1]), erased])
        fused, aux = self.model.fuse(stacked, torch.tensor([stacked.shape[0]], dtype=torch.long), erased)
        log_scale = aux.get("log_scale")
        keep = self.model.usable_cavs(log_scale).tolist() if log_scale is not None else [True] * len(parts)
        return fused, keep

    @torch.no_grad()
    def ego_only(self, frame: FrameFusion) -> tuple[np.ndarray, np.ndarray]:
        """The same model's output for the frame's ego alone (no CAV: the cooperation control,
        what :meth:`finish` gives for no CAV), reusing the frame's intra-vehicle step: (boxes, scores)."""
        if frame.ego is None:
            raise RuntimeInputError("EgoProcessor.ego_only: the frame has no ego feature")
        for task in frame.tasks:
            task.result()
        if self.incremental:
            context = frame.context if frame.context is not None else self.model.fusion.ego_context(frame.ego)
            fused = self.model.fusion.combine(context, torch.zeros_like(frame.ego))
        else:
            fused = self.model.fusion(frame.ego, torch.ones(1, dtype=torch.long, device=frame.ego.device))
        cls, reg = self.model.head(fused)
        return self.model.decode({"cls": cls, "reg": reg})[0]
