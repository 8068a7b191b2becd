"""`v2vlc study run`: generate the splits, train every run of a study spec, evaluate it, and commit
its record (study.records). Resumable at every level, on this machine or a fresh clone:

- a run whose record exists (and matches the spec) is done: nothing of it is redone;
- an unfinished training continues from its RUN_DIR/last.pt (`v2vlc train` resumes);
- a trained run whose record is missing is only evaluated;
- a run that others start from (the pretraining runs, Scheme I V2VAM for the default) has its
  best checkpoint copied next to the records, so its dependants can train on another machine.

Every step prints the `v2vlc ...` command that redoes it alone. Training runs in a subprocess
(exactly that command); evaluation runs in this process, where the test frames are decoded once
per split and, for runs on the same frozen encoder, encoded once (``EncodedFrames``).
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from collections import OrderedDict
from datetime import UTC, datetime
from pathlib import Path

import torch

from ..channel.spec import override_text
from ..errors import ConfigError
from .records import (
    RECORD_VERSION,
    atomic_write_bytes,
    checkpoint_copy_path,
    matched_path,
    pack_matched,
    read_record,
    record_path,
    write_record,
)
from .spec import INIT_NONE, SPLITS, TEST_SPLITS, RunSpec, StudySpec, eval_jobs, inference_job, job_tag


def cmd_str(args: list[str]) -> str:
    return " ".join(shlex.quote(str(a)) for a in args)


def run_cli(args: list[str]) -> None:
    """Run one `v2vlc` command in a subprocess (exactly what the printed command does)."""
    res = subprocess.run([sys.executable, "-m", "v2vlc_core.cli.main", *map(str, args)], env=os.environ.copy())
    if res.returncode != 0:
        raise RuntimeError(f"step failed (exit {res.returncode}): v2vlc {cmd_str(args)}")


def ensure_data(spec: StudySpec, log=print) -> None:
    """Generate each split of the study that is not there yet."""
    for split in SPLITS:
        target = Path(spec.data_root) / split
        if target.is_dir() and any(target.iterdir()):
            continue
        args = spec.split_command(split)
        log(f"[study] data: v2vlc {cmd_str(args)}")
        run_cli(args)


def run_dir(spec: StudySpec, run: RunSpec) -> Path:
    return Path(spec.out) / "runs" / run.run_id


def init_checkpoint(spec: StudySpec, run: RunSpec) -> Path | None:
    """The checkpoint ``run`` starts from: its dependency's committed copy (None for init: none).
    A run that became a dependency after it finished (a row added to the spec later) has no copy:
    it is made then from the run's own folder, where this machine still has it."""
    dep = spec.dependency(run)
    if dep is None:
        return None
    path = checkpoint_copy_path(spec.records, dep.run_id)
    if path.is_file():
        return path
    local = run_dir(spec, dep) / "best.pt"
    if is_done(spec, dep):
        if not local.is_file():
            raise ConfigError(f"study {spec.name}: {run.run_id} starts from {dep.run_id}, which finished before "
                              f"anything started from it: its checkpoint was not kept in {path.parent} and "
                              f"{local} is not on this machine (delete {record_path(spec.records, dep.run_id)} "
                              "to train it again)")
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(local, path)
        return path
    raise ConfigError(f"study {spec.name}: {run.run_id} starts from {dep.run_id}, whose checkpoint {path} "
                      "is missing (run the study without --only, or that run first)")


def train_args(spec: StudySpec, run: RunSpec, init: Path | None) -> list[str]:
    """The `v2vlc train` arguments of one run."""
    data = Path(spec.data_root)
    args = ["train", run.config, "--scheme", run.scheme, "--data", str(data / "train"), "--val",
            str(data / "validate"), "--out", str(run_dir(spec, run)), "--epochs", str(run.epochs),
            "--seed", str(run.seed)]
    if spec.max_train_frames:
        args += ["--max-frames", str(spec.max_train_frames)]
    if init is not None:
        args += ["--init-from", str(init)]
    if run.freeze_encoder:
        args.append("--freeze-encoder")
    for key, value in run.overrides.items():
        args += ["--set", f"{key}={json.dumps(value) if not isinstance(value, str) else value}"]
    return args


def eval_args(spec: StudySpec, checkpoint: Path, split: str, channel: str, p, ego_only: bool) -> list[str]:
    """The `v2vlc eval` arguments that redo one evaluation of the study alone."""
    args = ["eval", str(checkpoint), "--data", str(Path(spec.data_root) / split), "--seed", str(spec.eval_seed)]
    if ego_only:
        return args + ["--ego-only"]
    job = inference_job(spec, channel, p, ego_only)
    if len(job) == 4:   # a packet evaluation: its rate is in the packet channel's keys
        return args + ["--channel", override_text(job[3])]
    args += ["--channel", channel]
    return args + (["--p", str(p)] if p is not None else [])


def _trained(run: RunSpec, folder: Path) -> bool:
    hist = folder / "history.json"
    if not hist.is_file():
        return False
    h = json.loads(hist.read_text())
    return "train_seconds" in h and len(h.get("epochs", [])) >= run.epochs


# overrides that change how fast a run goes, never what it computes: not part of a record's identity
SPEED_ONLY = ("train.feature_cache", "train.num_workers")


def spec_of_run(spec: StudySpec, run: RunSpec) -> dict:
    """What a record must match to count as this run of this spec."""
    overrides = {k: v for k, v in run.overrides.items() if k not in SPEED_ONLY}
    out = {"config": run.config, "scheme": run.scheme, "seed": run.seed, "init": run.init,
           "freeze_encoder": run.freeze_encoder, "epochs": run.epochs, "overrides": overrides,
           "sweep": run.sweep, "splits": {k: list(v) for k, v in spec.splits.items()},
           "data_seed": spec.data_seed, "max_train_frames": spec.max_train_frames, "eval_seed": spec.eval_seed}
    if run.packet:   # only then: the records of runs without packet evaluations keep their identity
        out["packet"] = spec.packet.as_dict()
    if run.repair:
        out["repair_p"] = list(spec.repair_p)
    if run.repeat:
        out["repeat"] = True
    return out


def is_done(spec: StudySpec, run: RunSpec) -> bool:
    """True when the run's record exists and was made by this spec; a record of another spec is
    an error (delete it, or the spec change, to go on)."""
    path = record_path(spec.records, run.run_id)
    if not path.is_file():
        return False
    rec = read_record(path)
    if rec.get("spec") != spec_of_run(spec, run):
        raise ConfigError(f"{path}: the record was made with other settings than study {spec.name} now "
                          f"asks for ({rec.get('spec')} vs {spec_of_run(spec, run)}); delete the record to redo "
                          "the run, or restore the spec")
    return True


def run_state(spec: StudySpec, run: RunSpec) -> str:
    """"done" (record written), "trained" (to evaluate), "training" (last.pt there) or "to do"."""
    if record_path(spec.records, run.run_id).is_file():
        return "done"
    folder = run_dir(spec, run)
    if _trained(run, folder):
        return "trained"
    return "training" if (folder / "last.pt").is_file() else "to do"


class EncodedFrames:
    """Clean shared features of test frames, kept per (encoder weights, split) for the runs that
    share a frozen encoder (bounded: the ``limit`` most recent encoders)."""

    def __init__(self, limit: int = 3):
        self.limit = limit
        self._store: OrderedDict = OrderedDict()

    def encoder(self, model, split: str):
        """``encode(batch) -> clean features`` for run_inference_jobs, memoised per frame."""
        from ..train.frozen_features import encoder_digest

        key = (encoder_digest(model), json.dumps(model.cfg.to_dict()["pillars"], sort_keys=True), split)
        store = self._store.setdefault(key, {})
        self._store.move_to_end(key)
        while len(self._store) > self.limit:
            self._store.popitem(last=False)

        def encode(batch):
            frame = tuple(f"{m['scenario']}/{m['timestamp']}" for m in batch["meta"])
            if frame not in store:
                store[frame] = model.encode_batch(batch)
            return store[frame]
        return encode


def _split_input(spec: StudySpec, split: str, model, cfg, datasets: dict, encoded: EncodedFrames):
    """(loader, encode) of one test split for a model: the split's dataset shared by every run with
    the same data and pillar settings, and the memo of its frozen encoder (None: it trains one)."""
    from ..data.dataset import CoopDataset
    from ..eval.evaluate import make_loader

    key = (split, json.dumps([cfg.to_dict()["data"], cfg.to_dict()["pillars"]], sort_keys=True))
    if key not in datasets:
        datasets[key] = CoopDataset(Path(spec.data_root) / split, cfg, train=False)
    loader = make_loader(None, cfg, train=False, batch_size=1, dataset=datasets[key])
    return loader, (encoded.encoder(model, split) if cfg.train.freeze_encoder else None)


def evaluate_run(spec: StudySpec, run: RunSpec, checkpoint: Path, datasets: dict, encoded: EncodedFrames,
                 log=print) -> tuple[dict, bytes]:
    """Every evaluation of one run: (evals for the record, matched-frames .npz bytes)."""
    from ..checkpoint import load_model
    from ..eval.bootstrap import bootstrap_matched, precompute, scene_groups
    from ..eval.evaluate import run_inference_jobs

    model, cfg, _state = load_model(checkpoint)
    evals, matched, split_frames = {}, {}, {}
    jobs = eval_jobs(spec, run)
    for split in dict.fromkeys(j[0] for j in jobs):
        split_jobs = [j for j in jobs if j[0] == split]
        loader, encode = _split_input(spec, split, model, cfg, datasets, encoded)
        t0 = time.perf_counter()
        per_job = run_inference_jobs(model, loader, [inference_job(spec, c, p, ego) for _, c, p, ego in split_jobs],
                                     seed=spec.eval_seed,
                                     progress=False, encode=encode)
        seconds = (time.perf_counter() - t0) / len(split_jobs)
        split_frames[split] = per_job[0]
        groups = scene_groups(per_job[0])
        for (_, channel, p, ego), frames in zip(split_jobs, per_job):
            tag = job_tag(split, channel, p, ego)
            m = precompute(frames)
            ci = bootstrap_matched(m, groups, spec.bootstrap, bootstrap_seed=0)
            matched[tag] = m
            evals[tag] = {"split": split, "channel": "none" if ego else channel, "p": p, "ego_only": ego,
                          **{k: round(ci[k]["value"], 6) for k in ("ap_30", "ap_50", "ap_70")},
                          "ci": {k: [round(ci[k]["lo"], 6), round(ci[k]["hi"], 6)] for k in ("ap_50", "ap_70")},
                          "frames": len(frames), "scenes": len(groups), "seconds": round(seconds, 2),
                          "command": "v2vlc " + cmd_str(eval_args(spec, checkpoint, split, channel, p, ego))}
            log(f"[study] eval {run.run_id} {tag}: AP50 {evals[tag]['ap_50']:.3f} AP70 {evals[tag]['ap_70']:.3f}")
    return evals, pack_matched(matched, split_frames)


def repair_quality(spec: StudySpec, run: RunSpec, checkpoint: Path, datasets: dict, encoded: EncodedFrames) -> dict:
    """Per test split the repair statistics at each Lossy p of ``spec.repair_p``
    (``eval.repair_stats.collect_repair_stats``; the command that redoes one split alone with it)."""
    from ..checkpoint import load_model
    from ..eval.repair_stats import collect_repair_stats

    model, cfg, _state = load_model(checkpoint)
    out = {}
    for split in TEST_SPLITS:
        loader, encode = _split_input(spec, split, model, cfg, datasets, encoded)
        per_p = collect_repair_stats(model, loader, ps=spec.repair_p, seed=spec.eval_seed, progress=False, encode=encode)
        args = ["eval", str(checkpoint), "--data", str(Path(spec.data_root) / split), "--seed", str(spec.eval_seed),
                "--repair-stats", "--p-sweep", ",".join(f"{p:g}" for p in spec.repair_p)]
        out[split] = {"per_p": per_p, "command": "v2vlc " + cmd_str(args)}
    return out


def _machine() -> dict:
    return {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "torch": torch.__version__, "cuda": torch.cuda.is_available()}


def finish_run(spec: StudySpec, run: RunSpec, datasets: dict, encoded: EncodedFrames, log=print) -> dict:
    """Train (or resume) and evaluate one run, then write its record; returns the record."""
    folder = run_dir(spec, run)
    init = init_checkpoint(spec, run)
    args = train_args(spec, run, init)
    log(f"[study] train {run.run_id}: v2vlc {cmd_str(args)}")
    if not _trained(run, folder):
        run_cli(args)
    hist = json.loads((folder / "history.json").read_text())
    t0 = time.perf_counter()
    evals, matched = evaluate_run(spec, run, folder / "best.pt", datasets, encoded, log=log)
    repair = repair_quality(spec, run, folder / "best.pt", datasets, encoded) if run.repair else None
    atomic_write_bytes(matched_path(spec.records, run.run_id), matched)
    if spec.has_dependants(run):
        dest = checkpoint_copy_path(spec.records, run.run_id)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(folder / "best.pt", dest)
    record = {
        "version": RECORD_VERSION, "study": spec.name, "run_id": run.run_id, "key": run.key,
        "config": run.config, "scheme": run.scheme, "seed": run.seed, "tag": run.tag, "pretrain": run.pretrain,
        "spec": spec_of_run(spec, run),
        "init_from_run": None if run.init == INIT_NONE else spec.dependency(run).run_id,
        "data": {"root": spec.data_root, "commands": ["v2vlc " + cmd_str(spec.split_command(s)) for s in SPLITS]},
        "train": {"command": "v2vlc " + cmd_str(args), "seconds": hist.get("train_seconds"),
                  "best_val_ap_50": hist.get("best_ap_50"), "feature_range": hist.get("feature_range_best"),
                  "epochs": [{k: e.get(k) for k in ("epoch", "lr", "seconds", "wall_seconds", "loss_total",
                                                        "val_ap_50", "val_ap_70")}
                             for e in hist.get("epochs", [])]},
        "eval_seconds": round(time.perf_counter() - t0, 1), "evals": evals, "machine": _machine(),
        **({"repair": repair} if repair is not None else {}),
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    write_record(spec.records, record)
    return record


def same_lineage(spec: StudySpec, run: RunSpec, other: StudySpec) -> bool:
    """True when ``run`` starts from the same chain of runs in ``spec`` as in ``other``: a record's
    identity names its init by row (``init: cpu_v2vam__ideal``), and that row may itself start
    elsewhere in another study (v3's Scheme I V2VAM starts from F-Cooper, v2's from No Fusion)."""
    dep = spec.dependency(run)
    try:
        theirs = other.dependency(other.run_by_key(run.key, run.seed))
    except ConfigError:
        return False
    if dep is None or theirs is None:
        return dep is None and theirs is None
    return (dep.run_id == theirs.run_id and spec_of_run(spec, dep) == spec_of_run(other, theirs)
            and same_lineage(spec, dep, other))


def adopt_run(spec: StudySpec, run: RunSpec, log=print) -> bool:
    """Adopt ``run`` from a study of ``spec.reuse`` that finished the same run (the same identity,
    started from the same chain of runs, every evaluation this spec asks for): its record, marked
    ``adopted_from``, its matched frames and, where this spec's runs start from it, its kept
    checkpoint are copied into this study's records (the record last: a copy cut short leaves the
    run to do). True when adopted."""
    from .spec import load_spec

    want = spec_of_run(spec, run)
    needed = {job_tag(*job) for job in eval_jobs(spec, run)}
    kept = spec.has_dependants(run)
    for name in spec.reuse:
        other = load_spec(name)
        src = record_path(other.records, run.run_id)
        if not src.is_file():
            continue
        rec = read_record(src)
        if (rec.get("spec") != want or not needed <= set(rec["evals"]) or (run.repair and "repair" not in rec)
                or not same_lineage(spec, run, other)):
            continue
        files = [(matched_path(other.records, run.run_id), matched_path(spec.records, run.run_id))]
        if kept:
            files.append((checkpoint_copy_path(other.records, run.run_id), checkpoint_copy_path(spec.records, run.run_id)))
        if not all(a.is_file() for a, _ in files):
            continue
        for a, b in files:
            b.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(a, b)
        write_record(spec.records, {**rec, "study": spec.name, "adopted_from": other.name})
        log(f"[study] {run.run_id}: adopted from study {other.name} ({src}), not trained again")
        return True
    return False


def select_runs(spec: StudySpec, only: list[str] | None, seeds: list[int] | None) -> list[RunSpec]:
    """The runs to do: all, or those whose key or run id is in ``only``, of ``seeds`` (all if None)."""
    known = {r.key for r in spec.runs} | {r.run_id for r in spec.runs}
    unknown = sorted(set(only or []) - known)
    if unknown:
        raise ConfigError(f"study run: unknown run(s) {unknown} in --only; known: {', '.join(sorted(known))}")
    bad_seeds = sorted(set(seeds or []) - {r.seed for r in spec.runs})
    if bad_seeds:
        raise ConfigError(f"study run: seed(s) {bad_seeds} not in study {spec.name}")
    return [r for r in spec.runs if (not only or r.key in only or r.run_id in only)
            and (seeds is None or r.seed in seeds)]


def run_study(spec: StudySpec, only: list[str] | None = None, seeds: list[int] | None = None, log=print) -> list[dict]:
    """Do every selected run that is not done; returns the records written by this call."""
    todo = select_runs(spec, only, seeds)
    ensure_data(spec, log=log)
    datasets: dict = {}
    encoded = EncodedFrames()
    written = []
    t0 = time.perf_counter()
    for i, run in enumerate(todo, 1):
        if is_done(spec, run) or adopt_run(spec, run, log=log):
            log(f"[study] {i}/{len(todo)} {run.run_id}: done ({record_path(spec.records, run.run_id)})")
            continue
        log(f"[study] {i}/{len(todo)} {run.run_id} ({(time.perf_counter() - t0) / 60:.1f} min into this call)")
        written.append(finish_run(spec, run, datasets, encoded, log=log))
    log(f"[study] {len(written)} run(s) finished in {(time.perf_counter() - t0) / 60:.1f} min; records in {spec.records}")
    return written
