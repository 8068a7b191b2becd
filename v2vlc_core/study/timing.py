"""How long a study takes: its finished runs at their own pace, and an estimate for the rest.

A record's wall seconds count every second its process existed, including the time the machine
was shared with another job or the study was paused (a stopped process's epochs keep counting).
Pausing hits a few epochs of a run, not all of them, so each run is also timed at its median
epoch: ``paced`` = median epoch x epochs. A run not done yet is estimated from a finished run that
costs the same per epoch (same config, same frozen / trained encoder, same model overrides) and
from the evaluation time of a finished run with the same evaluations; the finished runs of the
studies it reuses count for that too (a new study on the same data has no pace of its own yet).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import median

from .spec import RunSpec, StudySpec


def epoch_seconds(record: dict) -> list[float]:
    """Each epoch's wall seconds: with its validation where the record has it (``wall_seconds``),
    else its training steps alone (older records)."""
    epochs = record["train"]["epochs"]
    key = "wall_seconds" if epochs and all(e.get("wall_seconds") is not None for e in epochs) else "seconds"
    return [float(e[key] or 0.0) for e in epochs]


def paced_train_seconds(record: dict) -> float:
    """The run's training time at its median epoch: median epoch seconds x epochs."""
    secs = epoch_seconds(record)
    return median(secs) * len(secs) if secs else 0.0


def _cost_key(run: RunSpec) -> tuple:
    # what sets the cost of an epoch; train.* overrides (schedule, warm-up, cache) do not
    model = tuple(sorted((k, str(v)) for k, v in run.overrides.items() if not k.startswith("train.")))
    return run.config, run.freeze_encoder, model


def _eval_key(run: RunSpec) -> tuple:
    return run.sweep, run.packet, run.repair


@dataclass
class StudyTime:
    """Finished runs (wall and paced training, evaluation) and the estimate for the rest."""

    done: int = 0
    adopted: int = 0        # of the done: records adopted from another study (its times not counted)
    train_wall_s: float = 0.0
    train_paced_s: float = 0.0
    eval_s: float = 0.0
    todo_estimated: int = 0
    todo_s: float = 0.0
    todo_unknown: list[str] = field(default_factory=list)
    paces_from: tuple = ()  # the other studies whose finished runs gave paces

    def lines(self) -> list[str]:
        h = 3600.0
        adopted = f" ({self.adopted} adopted from another study, not counted)" if self.adopted else ""
        out = [f"finished {self.done} runs{adopted}: training {self.train_wall_s / h:.1f} h wall, "
               f"{self.train_paced_s / h:.1f} h at each run's median epoch; evaluation {self.eval_s / h:.1f} h"]
        if self.todo_estimated or self.todo_unknown:
            out.append(f"to do {self.todo_estimated + len(self.todo_unknown)} runs: about {self.todo_s / h:.1f} h "
                       f"for the {self.todo_estimated} with a finished run of the same cost per epoch"
                       + (f" (paces also from study {', '.join(self.paces_from)})" if self.paces_from else "")
                       + (f"; no estimate yet for {len(self.todo_unknown)} ({', '.join(self.todo_unknown)})"
                          if self.todo_unknown else ""))
        return out


def _finished(spec: StudySpec, records: dict[str, dict]) -> list[tuple[RunSpec, dict]]:
    runs = {r.run_id: r for r in spec.runs}
    return [(runs[i], rec) for i, rec in records.items() if i in runs]


def study_time(spec: StudySpec, records: dict[str, dict], reused: list | tuple = ()) -> StudyTime:
    """The time of ``spec``'s finished runs (``records``: run id -> record) and an estimate of
    the rest at the finished runs' paces; ``reused``: ``(spec, records)`` of other studies (those
    ``spec`` reuses, :func:`reused_studies`), whose finished runs give the paces this one lacks."""
    done = _finished(spec, records)
    pace: dict[tuple, float] = {}       # cost key -> median epoch seconds
    eval_by_key: dict[str, float] = {}  # row key -> evaluation seconds
    eval_by_kind: dict[tuple, list[float]] = {}
    t = StudyTime(done=len(done))
    for _, rec in done:
        if rec.get("adopted_from"):   # trained and evaluated by another study, not by this one
            t.adopted += 1
        else:
            t.train_wall_s += float(rec["train"].get("seconds") or 0.0)
            t.train_paced_s += paced_train_seconds(rec)
            t.eval_s += float(rec.get("eval_seconds") or 0.0)
    # this study's own paces first; another study's fill only what this one has not timed
    for other, other_records in [(spec, records), *reused]:
        kinds: dict[tuple, list[float]] = {}
        used = False
        for run, rec in _finished(other, other_records):
            eval_s = float(rec.get("eval_seconds") or 0.0)
            secs = epoch_seconds(rec)
            if secs and _cost_key(run) not in pace:
                pace[_cost_key(run)] = median(secs)
                used = used or other is not spec
            eval_by_key.setdefault(run.key, eval_s)
            kinds.setdefault(_eval_key(run), []).append(eval_s)
        for kind, secs in kinds.items():
            eval_by_kind.setdefault(kind, secs)
        if used:
            t.paces_from += (other.name,)
    for run in spec.runs:
        if run.run_id in records:
            continue
        per_epoch = pace.get(_cost_key(run))
        ev = eval_by_key.get(run.key)
        if ev is None and _eval_key(run) in eval_by_kind:
            ev = median(eval_by_kind[_eval_key(run)])
        if per_epoch is None or ev is None:
            t.todo_unknown.append(run.run_id)
            continue
        t.todo_estimated += 1
        t.todo_s += per_epoch * run.epochs + ev
    return t


def reused_studies(spec: StudySpec) -> list[tuple[StudySpec, dict]]:
    """``(spec, records)`` of each study ``spec`` reuses (its ``reuse``), for :func:`study_time`."""
    from .records import read_records
    from .spec import load_spec

    return [(other, read_records(other.records)) for other in map(load_spec, spec.reuse)]
