"""The paper's study on the digital twin: train every method in Scheme I and Scheme II, evaluate
under Ideal / Lossy / Ch-Lossy on the test split and the held-out-style split, sweep a fixed loss
probability, and write one results JSON from which `docs/RESULTS.md` is generated.

Resumable: a finished training run (its `best.pt` + `history.json` with `train_seconds`) is not
redone, a finished evaluation (its JSON in `evals/`) is not recomputed. Every step prints the
`v2vlc ...` command that redoes it alone.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

from .channel.spec import DRAW_P, MODEL_MODES

# (config, scheme) pairs of Tables I, II and IV. No Fusion never receives a shared feature, so
# one model serves both schemes.
SCHEME_I = ["cpu_none", "cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_v2vam", "cpu_v2vam_lcrn"]
SCHEME_II = ["cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_v2vam_lcrn", "cpu_avefuse", "cpu_v2vam_wo_intra",
             "cpu_v2vam_wo_inter", "cpu_v2vam", "cpu_avefuse_lcrn"]
RUNS = [(c, "ideal") for c in SCHEME_I] + [(c, "lossy") for c in SCHEME_II]
SPLITS = ("test", "test_heldout")
CHANNELS = MODEL_MODES
CURVE_P = tuple(round(0.1 * i, 1) for i in range(11))


def run_id(config: str, scheme: str) -> str:
    return f"{config}__{scheme}"


def _cmd_str(args: list[str]) -> str:
    return " ".join(shlex.quote(a) for a in args)


def ensure_data(data_dir: Path, sizes: dict, seed: int, log=print) -> None:
    """Generate the four splits of the study if they are not there yet."""
    for split, (scenes, frames) in sizes.items():
        target = data_dir / split
        if target.is_dir() and any(target.iterdir()):
            continue
        cmd = ["v2vlc", "scenes", "generate", "--out", str(data_dir), "--split", split, "--scenes", str(scenes),
               "--frames", str(frames), "--seed", str(seed + {"train": 0, "validate": 1, "test": 2,
                                                              "test_heldout": 3}[split]), "--binary-pcd"]
        log(f"[study] data: {_cmd_str(cmd)}")
        _run_cli(cmd[1:])


def _run_cli(args: list[str]) -> None:
    """Run one `v2vlc` command in a subprocess (exactly what the printed command does)."""
    res = subprocess.run([sys.executable, "-m", "v2vlc_core.cli.main", *args], env=os.environ.copy())
    if res.returncode != 0:
        raise RuntimeError(f"step failed (exit {res.returncode}): v2vlc {_cmd_str(args)}")


def train_runs(out: Path, data_dir: Path, epochs: int, max_frames: int, runs=RUNS, log=print) -> dict:
    """Train every (config, scheme) run that is not finished yet; returns run info by id."""
    info = {}
    for i, (config, scheme) in enumerate(runs, 1):
        rid = run_id(config, scheme)
        run_dir = out / "runs" / rid
        args = ["train", config, "--scheme", scheme, "--data", str(data_dir / "train"), "--val",
                str(data_dir / "validate"), "--out", str(run_dir), "--epochs", str(epochs)]
        if max_frames:
            args += ["--max-frames", str(max_frames)]
        hist_path = run_dir / "history.json"
        done = hist_path.is_file() and "train_seconds" in json.loads(hist_path.read_text())
        log(f"[study] train {i}/{len(runs)} {rid}{' (done)' if done else ''}: v2vlc {_cmd_str(args)}")
        if not done:
            _run_cli(args)
        hist = json.loads(hist_path.read_text())
        info[rid] = {"config": config, "scheme": scheme, "command": f"v2vlc {_cmd_str(args)}",
                     "train_seconds": hist.get("train_seconds"), "best_val_ap_50": hist.get("best_ap_50"),
                     "feature_range": hist.get("feature_range_best"), "checkpoint": str(run_dir / "best.pt")}
    return info


def _eval_step(rid: str, run: dict, evals_dir: Path, data_dir: Path, split: str, channel: str, p, seed: int,
               max_frames: int):
    """(tag, JSON path, `v2vlc eval` arguments) of one evaluation of the study."""
    tag = f"{rid}__{split}__{channel}__{'U' if p is DRAW_P else p}"
    path = evals_dir / f"{tag}.json"
    args = ["eval", run["checkpoint"], "--data", str(data_dir / split), "--channel", channel,
            "--seed", str(seed), "--json", str(path)]
    if p is not None:
        args += ["--p", str(p)]
    if max_frames:
        args += ["--max-frames", str(max_frames)]
    return tag, path, args


def eval_runs(out: Path, data_dir: Path, runs_info: dict, seed: int, max_frames: int, log=print) -> list[dict]:
    """Evaluate every run under every channel on both test splits, plus the loss sweep."""
    from .checkpoint import load_model
    from .data.dataset import CoopDataset
    from .eval.evaluate import make_loader, result_record, run_inference_jobs

    results = []
    # decoded frames of each split, shared by every model with the same data and pillar settings
    # (all CPU-scale configs): the PCD files are parsed once per split, not once per model
    datasets: dict[tuple, CoopDataset] = {}
    evals_dir = out / "evals"
    evals_dir.mkdir(parents=True, exist_ok=True)
    for rid, run in runs_info.items():
        jobs = [(split, ch, None) for split in SPLITS for ch in CHANNELS]
        if run["scheme"] == "lossy" or run["config"] in ("cpu_v2vam", "cpu_none"):
            jobs += [("test", "lossy", p) for p in CURVE_P]
        steps = [(job, _eval_step(rid, run, evals_dir, data_dir, *job, seed, max_frames)) for job in jobs]
        todo: dict[str, list] = {}
        for (split, channel, p), (tag, path, args) in steps:
            if not path.is_file():
                todo.setdefault(split, []).append((channel, p, tag, path, args))
        if todo:
            model, cfg, state = load_model(run["checkpoint"])
        for split, split_jobs in todo.items():
            # one pass over the split: each frame is encoded once for all of its channel jobs
            key = (split, json.dumps([cfg.to_dict()["data"], cfg.to_dict()["pillars"]], sort_keys=True))
            if key not in datasets:
                datasets[key] = CoopDataset(data_dir / split, cfg, train=False, max_frames=max_frames)
            loader = make_loader(data_dir / split, cfg, train=False, batch_size=1, max_frames=max_frames,
                                 dataset=datasets[key])
            t0 = time.perf_counter()
            per_job = run_inference_jobs(model, loader, [(c, p) for c, p, *_ in split_jobs], seed=seed,
                                         desc=f"{rid} {split}", progress=False)
            for (channel, p, tag, path, args), frames in zip(split_jobs, per_job):
                res = result_record(frames, cfg, state, channel, p, seed, run["checkpoint"], data_dir / split, t0)
                path.write_text(json.dumps(res, indent=2) + "\n")
                log(f"[study] eval {tag}: AP50 {res['ap_50']:.3f} AP70 {res['ap_70']:.3f}  (v2vlc {_cmd_str(args)})")
        for (split, channel, p), (_tag, path, args) in steps:
            res = json.loads(path.read_text())
            results.append({"run": rid, "config": run["config"], "scheme": run["scheme"], "split": split,
                            "channel": channel, "p": p, "sweep": p is not DRAW_P,
                            "ap_30": res["ap_30"], "ap_50": res["ap_50"], "ap_70": res["ap_70"],
                            "frames": res["frames"], "command": f"v2vlc {_cmd_str(args)}"})
    return results


def run_study(out: str | Path, data_dir: str | Path, sizes: dict, epochs: int, seed: int = 0,
              max_train_frames: int = 0, max_eval_frames: int = 0, runs=RUNS, log=print) -> Path:
    """The whole study; returns the path of results.json."""
    out, data_dir = Path(out), Path(data_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ensure_data(data_dir, sizes, seed, log=log)
    info = train_runs(out, data_dir, epochs, max_train_frames, runs=runs, log=log)
    evals = eval_runs(out, data_dir, info, seed, max_eval_frames, log=log)
    results = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "sizes": {k: list(v) for k, v in sizes.items()}, "epochs": epochs, "seed": seed,
        "wall_seconds_this_invocation": round(time.perf_counter() - t0, 1),
        "train_seconds_total": round(sum(r["train_seconds"] or 0 for r in info.values()), 1),
        "runs": info, "evals": evals,
    }
    path = out / "results.json"
    path.write_text(json.dumps(results, indent=2) + "\n")
    log(f"[study] wrote {path}")
    return path
