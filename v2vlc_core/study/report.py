"""docs/RESULTS_<study>.md from a study's committed records (study.records): Tables I-IV with a 95 %
interval in every cell, the seed mean and spread where a row has several training seeds, the
paper's number beside ours, the cooperation controls, the recipe's measured choices, the
AP-versus-p figure with interval bands, and the spec's claims checked against the intervals.

Intervals: two-stage bootstrap over scenes, then frames (eval.bootstrap). For a row with several
seeds the interval is that of the seed mean: every resample draws the same frames for every seed
(and, for a difference, for both rows), so what is shared cancels. A claim holds only when its
interval excludes 0 on every split and metric it names; an interval across 0 is a tie, printed
as "not supported".
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
from pathlib import Path

import numpy as np

from ..channel.spec import FRAGMENT_LOSS_KINDS
from ..errors import ResultsFormatError
from ..eval.bootstrap import fast_ap, resample_indices
from ..viz import method_colour, pyplot
from .paper import NAMES, PAPER
from .records import MatchedRecord, atomic_write_bytes, matched_path, read_records
from .spec import METRICS, TEST_SPLITS, StudySpec, packet_channel
from .timing import reused_studies, study_time

METRIC_INDEX = {"ap_30": 0, "ap_50": 1, "ap_70": 2}
SPLIT_NAME = {"test": "twin test", "test_heldout": "held-out style"}
TABLES = {
    "I": ("Table I - Scheme I (trained ideal)", "ideal",
          ["cpu_none", "cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_cobevt", "cpu_v2xvit", "cpu_avefuse", "cpu_v2vam"],
          ("ideal", "lossy__U")),
    "II": ("Table II - Scheme II (trained lossy)", "lossy",
           ["cpu_none", "cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_cobevt", "cpu_v2xvit", "cpu_v2vam_lcrn",
            "cpu_v2vam_elcrn", "cpu_v2vam_elcrn_cleannorm", "cpu_v2vam_elcrn_frame_cleannorm"], ("ideal", "lossy__U")),
    "III": ("Table III - Scheme II, Lossy vs Ch-Lossy (the paper gives no numbers here)", "lossy",
            ["cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_cobevt", "cpu_v2xvit", "cpu_v2vam_lcrn", "cpu_v2vam_elcrn"],
            ("lossy__U", "ch_lossy__U")),
    "IV": ("Table IV - Ablation (Scheme II, tested Lossy)", "lossy",
           ["cpu_none", "cpu_avefuse", "cpu_v2vam_wo_intra", "cpu_v2vam_wo_inter", "cpu_v2vam", "cpu_avefuse_lcrn",
            "cpu_v2vam_lcrn", "cpu_v2vam_elcrn", "cpu_v2vam_elcrn_nounc", "cpu_v2vam_elcrn_cleannorm",
            "cpu_v2vam_elcrn_nounc_cleannorm", "cpu_v2vam_elcrn_frame_cleannorm"], ("lossy__U",)),
}
# A run "did not train" when its best validation AP@0.5 stays below this share of its seed's
# pretraining (No Fusion, the ego's feature alone; in v2 the encoder + head every fusion run starts
# from): a fusion model can always fall back on the ego's feature, so a run below that has failed,
# and is marked as a failure wherever it appears, not read as a result (issue 16)
DID_NOT_TRAIN_SHARE = 0.5
METRIC_NAME = {"ap_50": "AP@0.5", "ap_70": "AP@0.7"}
CHANNEL_NAME = {"ideal": "ideal", "lossy__U": "lossy", "ch_lossy__U": "ch_lossy", "ego_only": "ego only"}
# the shipped default first: the element-aware recipe with its intact curriculum drawn per frame and
# clean-channel statistics, fine-tuned erasure-aware on Lossy and the packet channel mixed
# (configs/cpu_v2vam_elcrn_frame_known_mixed.yaml); else (a spec without that row) the defaults before
# it: the per-frame weights with those statistics, the per-CAV curriculum's weights with them, then
# those weights' own row, which the spec's texts call "the default"
DEFAULT_ROWS = ("cpu_v2vam_elcrn_frame_known_mixed__lossy", "cpu_v2vam_elcrn_frame_cleannorm__lossy",
                "cpu_v2vam_elcrn_cleannorm__lossy", "cpu_v2vam_elcrn__lossy")


def default_row(spec) -> str:
    """The row the report treats as the default: the first of :data:`DEFAULT_ROWS` in ``spec``."""
    keys = {r.key for r in spec.runs}
    return next((k for k in DEFAULT_ROWS if k in keys), DEFAULT_ROWS[-1])


def row_key(config: str, scheme: str) -> str:
    """The row of a config in a scheme; No Fusion is one row for both (it never receives a CAV feature)."""
    return "cpu_none__ideal" if config == "cpu_none" else f"{config}__{scheme}"


class StudyResults:
    """A study's records with their matched frames: seed means, intervals, paired differences."""

    def __init__(self, spec: StudySpec):
        self.spec = spec
        self.records = read_records(spec.records)
        self._matched: dict[str, MatchedRecord] = {}
        self._resamples: dict[str, tuple[list, str]] = {}   # split -> (frame indices per resample, their digest)
        self._curves: dict[tuple, np.ndarray] = {}
        self._untrained: dict[str, tuple[float, float]] | None = None

    def runs(self, key: str, seeds=None) -> list[dict]:
        """The finished runs of a row, by seed (only those of ``seeds`` when given)."""
        return sorted((r for r in self.records.values() if r["key"] == key and (seeds is None or r["seed"] in seeds)),
                      key=lambda r: r["seed"])

    def seeds(self, key: str, cell: str, split: str) -> set[int]:
        """The training seeds of a row that have evaluated ``cell`` on ``split``."""
        return {r["seed"] for r in self.runs(key) if f"{split}__{cell}" in r["evals"]}

    def _matched_of(self, rec: dict) -> MatchedRecord:
        rid = rec["run_id"]
        if rid not in self._matched:
            path = matched_path(self.spec.records, rid)
            if not path.is_file():
                raise ResultsFormatError(f"{path}: missing (the matched frames of run {rid})")
            self._matched[rid] = MatchedRecord(path)
        return self._matched[rid]

    def _indices(self, split: str, rec: dict) -> tuple[list, str]:
        """The split's bootstrap resamples (drawn once, from the first run asked) and their digest."""
        if split not in self._resamples:
            groups = self._matched_of(rec).groups(split)
            digest = hashlib.sha256(b"".join(
                [str(self.spec.bootstrap).encode()] + [g.astype(np.int64).tobytes() + b"|" for g in groups])).hexdigest()
            self._resamples[split] = (resample_indices(groups, self.spec.bootstrap, 0), digest)
        return self._resamples[split]

    def _run_curve(self, rec: dict, tag: str, split: str) -> np.ndarray:
        """(bootstrap, 3) AP per resample of one run's evaluation. Cached under the study's run folder,
        keyed by the matched file's bytes and the resamples: a report after one new record recomputes
        only that record's curves (each is 1,000 AP computations)."""
        idx, resample_digest = self._indices(split, rec)
        m = self._matched_of(rec)
        digest = hashlib.sha256(f"{m.digest}|{tag}|{resample_digest}".encode()).hexdigest()[:20]
        path = Path(self.spec.out) / "report_cache" / f"{rec['run_id']}__{tag}__{digest}.npy"
        try:
            curve = np.load(path, allow_pickle=False)
            if curve.shape == (len(idx), 3) and np.isfinite(curve).all():
                return curve
        except (OSError, ValueError):
            pass   # absent or unreadable: recompute
        curve = np.stack([fast_ap(m.matched(tag), i) for i in idx])
        try:
            buf = io.BytesIO()
            np.save(buf, curve, allow_pickle=False)
            atomic_write_bytes(path, buf.getvalue())
            # the same evaluation's entries under other digests (a record since rewritten, other
            # resamples) can never be read again
            for old in path.parent.glob(f"{rec['run_id']}__{tag}__*.npy"):
                if old != path and len(old.stem) == len(path.stem):
                    old.unlink(missing_ok=True)
        except OSError:
            pass   # a read-only run folder only costs the recomputation
        return curve

    def resampled(self, key: str, cell: str, split: str, seeds=None) -> np.ndarray | None:
        """(bootstrap, 3) seed-mean AP per resample of a row's cell, over ``seeds`` when given
        (None when no run has it)."""
        memo = (key, cell, split, None if seeds is None else tuple(sorted(seeds)))
        if memo in self._curves:
            return self._curves[memo]
        tag = f"{split}__{cell}"
        runs = [r for r in self.runs(key, seeds) if tag in r["evals"]]
        if not runs:
            return None
        keys = self._matched_of(runs[0]).keys(split)
        for r in runs[1:]:
            if self._matched_of(r).keys(split) != keys:
                raise ResultsFormatError(f"{r['run_id']}: evaluated on other {split} frames than {runs[0]['run_id']}")
        per_seed = [self._run_curve(r, tag, split) for r in runs]   # runs[0] first: it draws the resamples
        self._curves[memo] = np.mean(per_seed, axis=0)
        return self._curves[memo]

    def untrained(self) -> dict[str, tuple[float, float]]:
        """run_id -> (its best validation AP@0.5, its seed's pretraining's) for every finished run
        below :data:`DID_NOT_TRAIN_SHARE` of the pretraining (runs without one are not judged).
        Judged once: every table row and claim asks."""
        if self._untrained is not None:
            return self._untrained
        out = {}
        for run in self.spec.runs:
            rec = self.records.get(run.run_id)
            if rec is None or run.pretrain:
                continue
            pre = self.records.get(self.spec.pretrain_run(run.seed).run_id)
            best, ref = rec["train"].get("best_val_ap_50"), pre and pre["train"].get("best_val_ap_50")
            if best is not None and ref and best < DID_NOT_TRAIN_SHARE * ref:
                out[run.run_id] = (best, ref)
        self._untrained = out
        return out

    def untrained_rows(self, *keys: str) -> list[str]:
        """Those of ``keys`` with a run that did not train."""
        failed = {self.records[i]["key"] for i in self.untrained()}
        return [k for k in dict.fromkeys(keys) if k in failed]

    def cell(self, key: str, cell: str, split: str, metric: str, seeds=None) -> dict | None:
        """{mean, sd, n, lo, hi} of a row's cell over its seeds, or over ``seeds`` (None when not
        done yet)."""
        tag = f"{split}__{cell}"
        vals = [r["evals"][tag][metric] for r in self.runs(key, seeds) if tag in r["evals"]]
        if not vals:
            return None
        res = self.resampled(key, cell, split, seeds)[:, METRIC_INDEX[metric]]
        lo, hi = np.percentile(res, [2.5, 97.5])
        return {"mean": float(np.mean(vals)), "sd": float(np.std(vals, ddof=1)) if len(vals) > 1 else None,
                "n": len(vals), "lo": float(lo), "hi": float(hi)}

    def repair(self, key: str, split: str, p: float, stat: str) -> dict | None:
        """{mean, values} over the row's seeds of a repair statistic at Lossy p (None: not evaluated)."""
        vals = [s[stat] for r in self.runs(key) for s in r.get("repair", {}).get(split, {}).get("per_p", [])
                if isinstance(s.get("p"), (int, float)) and abs(s["p"] - p) < 1e-9 and s.get(stat) is not None]
        return {"mean": float(np.mean(vals)), "values": vals} if vals else None

    def difference(self, a: str, a_cell: str, b: str, b_cell: str, split: str, metric: str,
                   seeds=None) -> dict | None:
        """Seed-mean AP of (a, a_cell) minus (b, b_cell) with its paired 95 % interval, and
        ``per_seed``: the difference of each training seed both rows have (:func:`per_seed_differences`).
        Paired on the seeds too: both means are over the training seeds both have evaluated (or
        ``seeds``), so a row's extra seeds cannot pass for a difference of the rows; None when they
        share none."""
        if seeds is None:
            seeds = self.seeds(a, a_cell, split) & self.seeds(b, b_cell, split)
        if not seeds:
            return None
        ra, rb = self.resampled(a, a_cell, split, seeds), self.resampled(b, b_cell, split, seeds)
        ca, cb = self.cell(a, a_cell, split, metric, seeds), self.cell(b, b_cell, split, metric, seeds)
        if ra is None or rb is None:
            return None
        d = ra[:, METRIC_INDEX[metric]] - rb[:, METRIC_INDEX[metric]]
        lo, hi = np.percentile(d, [2.5, 97.5])
        return {"value": ca["mean"] - cb["mean"], "lo": float(lo), "hi": float(hi), "n_a": ca["n"], "n_b": cb["n"],
                "per_seed": per_seed_differences(self.runs(a, seeds), f"{split}__{a_cell}", self.runs(b, seeds),
                                                 f"{split}__{b_cell}", metric)}


def per_seed_differences(runs_a: list[dict], tag_a: str, runs_b: list[dict], tag_b: str, metric: str) -> dict[int, float]:
    """seed -> AP of run a minus run b of that seed, for the training seeds both rows have evaluated:
    the seed-to-seed spread the bootstrap over frames does not hold."""
    b_of = {r["seed"]: r["evals"][tag_b][metric] for r in runs_b if tag_b in r["evals"]}
    return {r["seed"]: r["evals"][tag_a][metric] - b_of[r["seed"]]
            for r in runs_a if tag_a in r["evals"] and r["seed"] in b_of}


def _f(v) -> str:
    return "–" if v is None else f"{v:.3f}"


def _cell_text(c: dict | None, paper) -> str:
    if c is None:
        return f"– ({_f(paper)})" if paper is not None else "–"
    spread = f" ±{c['sd']:.3f}" if c["sd"] is not None else ""
    ours = f"{c['mean']:.3f}{spread} [{c['lo']:.2f}, {c['hi']:.2f}]"
    return f"{ours} ({_f(paper)})" if paper is not None else ours


def _paper(table: str, config: str, cell: str):
    p = PAPER.get(table, {}).get(config)
    if isinstance(p, dict):
        return p.get({"ideal": "ideal", "lossy__U": "lossy"}.get(cell, "__"))
    return p


def _seeds_text(res: StudyResults, key: str) -> str:
    n = len(res.runs(key))
    want = len([r for r in res.spec.runs if r.key == key])
    return f"{n}/{want}" if want else "–"


def table_lines(res: StudyResults, table: str) -> list[str]:
    title, scheme, configs, cells = TABLES[table]
    lines = [f"### {title}", "", "| Method | Channel | seeds | Twin test AP@0.5 | AP@0.7 | Held-out style AP@0.5 | AP@0.7 |",
             "|---|---|---|---|---|---|---|"]
    for config in configs:
        key = row_key(config, scheme)
        if not any(r.key == key for r in res.spec.runs):
            continue
        for cell in cells:
            paper = _paper(table, config, cell)
            texts = [_cell_text(res.cell(key, cell, split, m), paper[2 * s + k] if paper else None)
                     for s, split in enumerate(TEST_SPLITS) for k, m in enumerate(METRICS)]
            mark = " (did not train)" if res.untrained_rows(key) else ""
            lines.append(f"| {NAMES.get(config, config)}{mark} | {CHANNEL_NAME[cell]} | {_seeds_text(res, key)} | "
                         + " | ".join(texts) + " |")
    return lines + [""]


def _diff_text(d: dict | None) -> str:
    if d is None:
        return "–"
    verdict = "" if d["lo"] > 0 or d["hi"] < 0 else " (tie)"
    return f"{d['value']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}]{verdict}"


def cooperation_lines(res: StudyResults) -> list[str]:
    """Each fusion row's gain from the other vehicles under Lossy (its AP minus the same model's
    ego-only AP), the default against the capacity-matched ego-only model, and per fixed p."""
    lines = ["## Cooperation controls", "",
             "Gain = AP with the CAVs (on the ideal channel, or under Lossy with p ~ U[0,1]) minus the SAME "
             "model fed only the ego's feature, on the same frames; 95 % paired interval of the seed mean. "
             "\"(tie)\": the interval contains 0. A Scheme I row whose Lossy gain is a tie has learnt to "
             "ignore what it cannot trust; a negative one is hurt by it. A gain over the model's own ego-only "
             "output also counts what its fusion loses when the CAVs are absent, so the last two columns "
             "compare it with the same model when every CAV feature is noise (Lossy at p = 1, rows evaluated "
             "at fixed p) and with No Fusion: a row that gains from its CAVs but not over noise, or not "
             "over No Fusion, does not use what they see.", "",
             "| Row | seeds | ideal-channel gain, test AP@0.5 | Lossy gain, test AP@0.5 | AP@0.7 | "
             "held-out AP@0.5 | AP@0.7 | Lossy minus every CAV noise, test AP@0.5 | Lossy minus No Fusion, "
             "test AP@0.5 |", "|---|---|---|---|---|---|---|---|---|"]
    keys = dict.fromkeys(r.key for r in res.spec.runs if not r.pretrain and not r.tag)
    no_fusion = res.spec.pretrain_run(res.spec.runs[0].seed).key
    for key in keys:
        diffs = [res.difference(key, "ideal", key, "ego_only", "test", "ap_50")]
        diffs += [res.difference(key, "lossy__U", key, "ego_only", s, m) for s in TEST_SPLITS for m in METRICS]
        if all(d is None for d in diffs):
            continue
        diffs += [res.difference(key, "lossy__U", key, "lossy__1.0", "test", "ap_50"),
                  res.difference(key, "lossy__U", no_fusion, "lossy__U", "test", "ap_50")]
        config, scheme = key.split("__")[:2]
        lines.append(f"| {NAMES.get(config, config)} ({'Scheme I' if scheme == 'ideal' else 'Scheme II'}) | "
                     f"{_seeds_text(res, key)} | " + " | ".join(_diff_text(d) for d in diffs) + " |")
    ego_row, default = "cpu_v2vam_elcrn_ego__lossy", default_row(res.spec)
    diffs = [res.difference(default, "ideal", ego_row, "ideal", "test", "ap_50")]
    diffs += [res.difference(default, "lossy__U", ego_row, "lossy__U", s, m) for s in TEST_SPLITS for m in METRICS]
    if any(d is not None for d in diffs):
        lines.append("| default minus the capacity-matched model trained without CAVs | – | "
                     + " | ".join(_diff_text(d) for d in diffs) + " | – | – |")
    ps = sorted({e["p"] for r in res.runs(default) for e in r["evals"].values()
                 if e["p"] is not None and e["split"] == "test" and e["channel"] == "lossy"})
    if ps:
        lines += ["", "Gain of the default per fixed p (twin test; p = 0: the ideal channel):", "",
                  "| p | " + " | ".join(f"{p:g}" for p in ps) + " |", "|---|" + "---|" * len(ps)]
        for m in METRICS:
            cells = [_diff_text(res.difference(default, f"lossy__{p}", default, "ego_only", "test", m)) for p in ps]
            lines.append(f"| gain {METRIC_NAME[m]} | " + " | ".join(c.replace(" [", "<br>[") for c in cells) + " |")
    return lines + [""]


def choices_lines(res: StudyResults) -> list[str]:
    """Each tagged run (a measured choice of the recipe) against the same row without the tag."""
    lines = ["## The recipe's choices, measured", "",
             "Each tagged run differs from the study's recipe in one choice; difference = tagged run minus the "
             "recipe's run of the same row and seed, paired 95 % interval.", "",
             "| Choice | cell | test AP@0.5 difference | AP@0.7 | training minutes (tagged / recipe) |",
             "|---|---|---|---|---|"]
    for run in res.spec.runs:
        if not run.tag or run.seed != res.spec.runs[0].seed:
            continue
        base = run.key.rsplit("__", 1)[0]
        tagged, recipe = res.runs(run.key), [r for r in res.runs(base) if r["seed"] == run.seed]
        minutes = " / ".join(f"{r[0]['train']['seconds'] / 60:.0f}" if r and r[0]["train"]["seconds"] else "–"
                             for r in (tagged, recipe))
        # No Fusion never receives a CAV feature: its Lossy cell is its ideal one
        for cell in ("ideal",) if run.config == "cpu_none" else ("ideal", "lossy__U"):
            diffs = [res.difference(run.key, cell, base, cell, "test", m) for m in METRICS]
            lines.append(f"| {run.key} | {CHANNEL_NAME[cell]} | " + " | ".join(_diff_text(d) for d in diffs)
                         + f" | {minutes} |")
    return lines + [""]


def claim_verdict(diffs: list[dict | None], expect: str) -> str:
    """"supported" when every interval lies on the claimed side of 0 ("greater": lo > 0, "less":
    hi < 0), "contradicted" when one lies on the other side, "pending" when a difference is
    missing, else "not supported (tie)". A verdict the intervals give is kept only when the
    training seeds agree: where both rows have two or more seeds, every seed's own difference
    (``per_seed``) must lie on the verdict's side of 0 in each cell that carries it, else "not
    supported (seeds disagree)"."""
    if not diffs or any(d is None for d in diffs):
        return "pending"
    right = [(d["lo"] > 0) if expect == "greater" else (d["hi"] < 0) for d in diffs]
    wrong = [(d["hi"] < 0) if expect == "greater" else (d["lo"] > 0) for d in diffs]
    sign = 1.0 if expect == "greater" else -1.0   # the claimed side of 0

    def seeds_agree(cells, side):
        return all(side * v > 0 for d in cells if len(d.get("per_seed") or {}) >= 2 for v in d["per_seed"].values())

    if all(right):
        return "supported" if seeds_agree(diffs, sign) else "not supported (seeds disagree)"
    if any(wrong):
        against = [d for d, w in zip(diffs, wrong) if w]
        return "contradicted" if seeds_agree(against, -sign) else "not supported (seeds disagree)"
    return "not supported (tie)"


def _seeds_diff_text(d: dict | None) -> str:
    """A claim cell's per-seed differences when it has two or more (`` (seeds +0.089 / +0.029)``)."""
    per = (d or {}).get("per_seed") or {}
    return f" (seeds {' / '.join(f'{per[s]:+.3f}' for s in sorted(per))})" if len(per) >= 2 else ""


def claims_lines(res: StudyResults) -> list[str]:
    """Every claim of the spec with its verdict, from the paired intervals."""
    lines = ["## Claims, checked against the intervals", "",
             "Generated: a claim is **supported** only when the paired 95 % interval of the difference lies "
             "on its side of 0 for every split and metric it names; **contradicted** when one lies on the "
             "other side; otherwise **not supported (tie)**; **pending** while a row has no finished run. "
             "The intervals are over scenes and frames, not training seeds: where both rows have two or "
             "more seeds, each seed's own difference is shown and must lie on the verdict's side of 0 "
             "too, else the claim is **not supported (seeds disagree)**.", ""]
    for c in res.spec.claims:
        diffs = {(s, m): res.difference(c.a, c.cell, c.b, c.b_cell, s, m) for s in c.splits for m in c.metrics}
        nums = "; ".join(f"{SPLIT_NAME[s]} {METRIC_NAME[m]} {_diff_text(d)}{_seeds_diff_text(d)}"
                         for (s, m), d in diffs.items())
        failed = res.untrained_rows(c.a, c.b)
        note = (f"; it compares with a run that did not train ({', '.join(f'`{k}`' for k in failed)})"
                if failed else "")
        lines.append(f"- **{claim_verdict(list(diffs.values()), c.expect)}**: {c.text} ({nums}{note})")
    return lines + [""]


def weights_after_channel(config: str, overrides: dict) -> int:
    """The weights a model has between the channel and its head's 1x1 convs: its repair and fusion
    modules' parameters (the encoder is before the channel). Built from the config, not trained."""
    from ..config import load_config, nested_overrides, with_overrides
    from ..models.detector import CooperativeDetector
    cfg = with_overrides(load_config(config), nested_overrides(overrides), where=f"{config} overrides")
    model = CooperativeDetector(cfg)
    return sum(p.numel() for m in (model.lcrn, model.fusion) if m is not None for p in m.parameters())


def _encoder_trained_sibling(res: StudyResults, rec: dict) -> dict | None:
    """A finished run of the same config, scheme, seed and overrides (so the same channel) that
    trained its encoder, when ``rec`` froze it."""
    if not rec["spec"].get("freeze_encoder"):
        return None
    same = ("config", "scheme", "seed")
    return next((r for r in res.records.values()
                 if all(r[k] == rec[k] for k in same) and not r["spec"].get("freeze_encoder")
                 and r["spec"].get("overrides", {}) == rec["spec"].get("overrides", {})), None)


def untrained_lines(res: StudyResults) -> list[str]:
    """The runs that did not train (:data:`DID_NOT_TRAIN_SHARE`), with their validation APs, what
    they could train after the channel, and the same run with its encoder trained where there is one."""
    failed = res.untrained()
    if not failed:
        return []
    lines = ["## Runs that did not train", "",
             f"Generated: a run whose best validation AP@0.5 stays below {DID_NOT_TRAIN_SHARE:.0%} of its seed's "
             "pretraining (No Fusion, the ego's feature alone: a fusion model can always fall back on it) failed "
             "to train. It is marked \"(did not train)\" in the tables and in every claim it enters: a failure to "
             "explain or fix, not a result. *Weights after the channel*: the parameters of its repair and fusion "
             "modules, all that lies between the lossy channel and the head's 1x1 convs; with the encoder frozen "
             "they and the head are all it trains, and with none of them it can only fit a per-location linear "
             "map to the fused noise. The last column is the same config, scheme and seed with its encoder "
             "trained too (the paper's end-to-end Scheme II), where that run is done.", "",
             "| run | best validation AP@0.5 | its pretraining's | encoder | weights after the channel "
             "| with its encoder trained: run, best validation AP@0.5 |", "|---|---|---|---|---|---|"]
    for run_id, (best, ref) in failed.items():
        rec = res.records[run_id]
        sibling = _encoder_trained_sibling(res, rec)
        other = (f"`{sibling['run_id']}`, {sibling['train']['best_val_ap_50']:.3f}" if sibling else "–")
        encoder = "frozen" if rec["spec"].get("freeze_encoder") else "trained"
        weights = weights_after_channel(rec["config"], rec["spec"].get("overrides", {}))
        lines.append(f"| `{run_id}` | {best:.3f} | {ref:.3f} | {encoder} | {weights:,} | {other} |")
    return lines + [""]


def repair_lines(res: StudyResults) -> list[str]:
    """The repair quality of the rows with ``repair: true`` (seed means) at each Lossy p of the spec."""
    keys = [k for k in dict.fromkeys(r.key for r in res.spec.runs if r.repair) if res.runs(k)]
    if not keys:
        return []
    lines = ["## Repair quality", "",
             "Over every CAV feature of the split, at a fixed Lossy p: the correlation of the repaired with the "
             "clean feature (mean over features), and the repaired feature's relative L1 error over the zero "
             "predictor's (1: no better than sending nothing); seed means (`v2vlc eval --repair-stats`).", "",
             "| Row | seeds | " + " | ".join(f"{SPLIT_NAME[s]}, p = {p:g}: corr / L1 vs zeros" for s in TEST_SPLITS
                                          for p in res.spec.repair_p) + " |",
             "|---|---|" + "---|" * (len(TEST_SPLITS) * len(res.spec.repair_p))]
    for k in keys:
        cells = []
        for split in TEST_SPLITS:
            for p in res.spec.repair_p:
                c, z = res.repair(k, split, p, "corr_repaired"), res.repair(k, split, p, "repaired_over_zero")
                cells.append("–" if c is None or z is None else f"{c['mean']:.3f} / {z['mean']:.3f}")
        lines.append(f"| {_row_name(k)} | {_seeds_text(res, k)} | " + " | ".join(cells) + " |")
    return lines + [""]


def target_check(res: StudyResults, t, split: str) -> tuple[str, str]:
    """(verdict "met" / "not met" / "pending", the numbers) of one target on one split."""
    def reference(key):
        # against another row's ideal channel (No Fusion: the paper's reference), else its own ego-only output
        return (t.base, "ideal") if t.base else (key, "ego_only")

    def gain(key, cell, seeds=None):
        return res.difference(key, cell, *reference(key), split, t.metric, seeds)

    if t.kind == "value":
        c = res.cell(t.a, t.cell, split, t.metric)
        if c is None:
            return "pending", "–"
        return ("met" if c["mean"] >= t.at_least else "not met"), f"{c['mean']:.3f} [{c['lo']:.3f}, {c['hi']:.3f}]"
    if t.kind == "gain":
        d = gain(t.a, t.cell)
        if d is None:
            return "pending", "–"
        return ("met" if d["value"] >= t.at_least and d["lo"] > 0 else "not met"), _diff_text(d)
    if t.kind == "gain_floor":
        ds = [(cell, gain(t.a, cell)) for cell in t.cells]
        if any(d is None for _, d in ds):
            return "pending", f"{sum(d is not None for _, d in ds)} of {len(ds)} cells"
        worst_cell, worst = min(ds, key=lambda cd: cd[1]["lo"])
        return ("met" if worst["lo"] >= t.at_least else "not met"), f"lowest bound {worst['lo']:+.3f} ({worst_cell})"
    if t.kind == "repair":
        r = res.repair(t.a, split, t.p, t.stat)
        if r is None:
            return "pending", "–"
        ok = r["mean"] >= t.at_least and (t.at_most is None or r["mean"] <= t.at_most)
        return ("met" if ok else "not met"), f"{r['mean']:.3f} ({len(r['values'])} seed{'s' * (len(r['values']) > 1)})"
    # a ratio of two rows' gains, each over the training seeds both rows have (as a difference is)
    def gain_seeds(key, cell):
        return res.seeds(key, cell, split) & res.seeds(*reference(key), split)
    shared = gain_seeds(t.a, t.cell) & gain_seeds(t.b, t.b_cell)
    num, den = (gain(t.a, t.cell, shared), gain(t.b, t.b_cell, shared)) if shared else (None, None)
    if num is None or den is None:
        return "pending", "–"
    if den["value"] <= 0:
        return "not met", f"the reference gain {den['value']:+.3f} is not positive"
    ratio = num["value"] / den["value"]
    return ("met" if ratio >= t.at_least else "not met"), f"{ratio_text(ratio, t.at_least)} ({num['value']:+.3f} / {den['value']:+.3f})"


def ratio_text(ratio: float, threshold: float) -> str:
    """``ratio`` as a whole percentage, or with one decimal where the whole one would sit on the
    other side of ``threshold`` than the ratio does (89.7 % is not 90 %: "not met: 90%" misreads)."""
    whole = round(ratio * 100)
    if (whole >= round(threshold * 100, 6)) != (ratio >= threshold):
        return f"{ratio:.1%}"
    return f"{ratio:.0%}"


def targets_lines(res: StudyResults) -> list[str]:
    """The issues' numeric targets, each checked per split from the records."""
    if not res.spec.targets:
        return []
    lines = ["## Targets, checked", "",
             "Generated from the records: each target of the issues on each split it names (seed means; a gain "
             "is the row's AP minus the same model fed only the ego's feature, with its paired 95 % interval; "
             "a gain target also needs the interval above 0). **pending** while a row has no finished run.", "",
             "| Target | " + " | ".join(SPLIT_NAME[s] for s in TEST_SPLITS) + " |", "|---|" + "---|" * len(TEST_SPLITS)]
    for t in res.spec.targets:
        cells = []
        for split in TEST_SPLITS:
            if split not in t.splits:
                cells.append("–")
                continue
            verdict, nums = target_check(res, t, split)
            cells.append(f"**{verdict}**: {nums}")
        lines.append(f"| {t.text} | " + " | ".join(cells) + " |")
    return lines + [""]


def plot_sweep(res: StudyResults, out_png: Path) -> bool:
    """AP@0.5 / AP@0.7 versus a fixed Lossy p on the twin test split, seed means with interval bands,
    No Fusion and the default's ego-only output as lines; the legend outside the axes."""
    keys = dict.fromkeys(r.key for r in res.spec.runs if r.sweep and not r.tag)
    default = default_row(res.spec)
    series = {}
    for key in keys:
        ps = sorted({e["p"] for r in res.runs(key) for e in r["evals"].values()
                     if e["p"] is not None and e["split"] == "test" and e["channel"] == "lossy"})
        if ps:
            series[key] = ps
    if not series:
        return False
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, metric in zip(axes, METRICS):
        top = 0.0
        for key, ps in series.items():
            config, scheme = key.split("__")[:2]
            cells = [res.cell(key, f"lossy__{p}", "test", metric) for p in ps]
            top = max([top] + [c["hi"] for c in cells])
            ax.plot(ps, [c["mean"] for c in cells], marker="o", ms=3, color=method_colour(config),
                    ls=":" if scheme == "ideal" else "-", lw=2.4 if key == default else 1.4,
                    label=f"{NAMES.get(config, config)} ({'Scheme I' if scheme == 'ideal' else 'Scheme II'})")
            ax.fill_between(ps, [c["lo"] for c in cells], [c["hi"] for c in cells], color=method_colour(config),
                            alpha=0.12, lw=0)
        for key, cell, style, label in (("cpu_none__ideal", "ideal", "--", "No Fusion"),
                                        (default, "ego_only", "-.", "default, ego only (same model)")):
            c = res.cell(key, cell, "test", metric)
            if c is not None:
                ax.axhline(c["mean"], color="black" if key.startswith("cpu_none") else method_colour(key), ls=style,
                           lw=1, label=label)
                ax.axhspan(c["lo"], c["hi"], color="grey", alpha=0.08, lw=0)
        ax.set_xlabel("fixed loss probability p (Lossy)")
        ax.set_ylabel(METRIC_NAME[metric])
        ax.set_ylim(0, min(1.0, np.ceil((top + 0.05) * 10) / 10))   # the top curves are where the differences are
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False)
    fig.suptitle("Twin test split: AP versus feature loss probability (seed means, 95 % bands)")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def packet_keys(res: StudyResults) -> list[str]:
    """The rows the study evaluates on the packet channel, in the spec's order."""
    return list(dict.fromkeys(r.key for r in res.spec.runs if r.packet))


def _row_name(key: str) -> str:
    """A row's display name; a tagged row (config__scheme__tag) shows its tag, so that it is not
    taken for its config's untagged row."""
    config, _scheme, *tag = key.split("__")
    return NAMES.get(config, config) + (f" [{tag[0]}]" if tag else "")


def _packet_cells(res: StudyResults, kind: str) -> list[tuple[float, str]]:
    """(rate, cell) of a packet curve: 0 % is the ideal channel's evaluation (nothing is lost)."""
    return [(0.0, "ideal")] + [(rate, f"{packet_channel(kind)}__{rate}") for rate in res.spec.packet.rates]


def study_packet_lines(res: StudyResults, figure: str | None = None) -> list[str]:
    """The packet-loss section from the study's own packet evaluations: per split and loss model,
    each packet row's AP and its cooperation gain (minus the same model ego-only, paired 95 %
    interval) against the fragment loss rate; the share of its ideal-channel gain each row keeps
    at 20 % Bernoulli loss, and whether it is ever below its own ego-only output."""
    keys = [k for k in packet_keys(res) if res.runs(k)]
    if res.spec.packet is None or not keys:
        return []
    pk = res.spec.packet
    lines = ["## Packet loss (the study's packet channel)", "",
             f"The link's packet channel offline (`channel.offline.packet_loss`): raw features in {pk.mtu}-byte "
             "fragments, each lost independently (Bernoulli) or in bursts (Gilbert-Elliott, mean burst "
             f"{pk.burst:g} fragments) at the mean rate given; a feature whose envelope is lost is lost whole, "
             "the others arrive with their erasures marked (known to the erasure-aware repair, unknown to the "
             "others). 0 % is the ideal channel. Cell: AP@0.5 / AP@0.7 (seed means), then the gain over the "
             "same model fed only the ego's feature, AP@0.5, 95 % paired interval (\"(tie)\": it contains 0).",
             ""]
    if figure:
        lines += [f"![AP versus fragment loss]({figure})", ""]
    for split in TEST_SPLITS:
        for kind in FRAGMENT_LOSS_KINDS:
            lines += [f"### {SPLIT_NAME[split]}, {kind} fragment loss", "",
                      "| fragment loss | " + " | ".join(f"{_row_name(k)} ({_seeds_text(res, k)} seeds)" for k in keys)
                      + " |", "|---|" + "---|" * len(keys)]
            for rate, cell in _packet_cells(res, kind):
                texts = []
                for k in keys:
                    a5, a7 = (res.cell(k, cell, split, m) for m in METRICS)
                    gain = res.difference(k, cell, k, "ego_only", split, "ap_50")
                    texts.append("–" if a5 is None else
                                 f"{a5['mean']:.3f} / {a7['mean']:.3f}<br>{_diff_text(gain)}")
                lines.append(f"| {rate:.0%} | " + " | ".join(texts) + " |")
            alone = [[res.cell(k, "ego_only", split, m) for m in METRICS] for k in keys]
            lines += ["| ego only | " + " | ".join("–" if c[0] is None else f"{c[0]['mean']:.3f} / {c[1]['mean']:.3f}"
                                                   for c in alone) + " |", ""]
        kept = []
        for k in keys:
            g0 = res.difference(k, "ideal", k, "ego_only", split, "ap_50")
            g20 = (res.difference(k, f"{packet_channel('bernoulli')}__0.2", k, "ego_only", split, "ap_50")
                   if 0.2 in pk.rates else None)
            below = [f"{rate:.0%} {kind}" for kind in FRAGMENT_LOSS_KINDS for rate, cell in _packet_cells(res, kind)
                     if (d := res.difference(k, cell, k, "ego_only", split, "ap_50")) is not None and d["hi"] < 0]
            share = (f"keeps {g20['value'] / g0['value']:.0%} of its ideal-channel gain at 20 % Bernoulli loss"
                     if g0 is not None and g20 is not None and g0["value"] > 0 else "ideal-channel gain not positive")
            kept.append(f"{_row_name(k)} {share}; " + (f"below its own ego-only output at {', '.join(below)}" if below
                                                       else "never below its own ego-only output"))
        lines += [f"{SPLIT_NAME[split]}: " + "; ".join(kept) + ".", ""]
    return lines


def plot_packet(res: StudyResults, out_png: Path) -> bool:
    """AP@0.5 / AP@0.7 versus the fragment loss rate, per test split: each packet row's seed mean
    (a marker of its own), Bernoulli solid with its interval band and bursty dashed (its band
    would cover nearly the same area twice), its ego-only output dotted."""
    keys = [k for k in packet_keys(res) if res.runs(k)]
    if res.spec.packet is None or not keys:
        return False
    plt = pyplot()
    fig, axes = plt.subplots(len(TEST_SPLITS), 2, figsize=(12, 4.2 * len(TEST_SPLITS)), squeeze=False)
    for row, split in enumerate(TEST_SPLITS):
        for ax, metric in zip(axes[row], METRICS):
            for k, marker in zip(keys, itertools.cycle("osD^vP")):
                colour = method_colour(k.split("__")[0])
                for kind, ls in zip(FRAGMENT_LOSS_KINDS, ("-", "--")):
                    pts = [(rate, c) for rate, cell in _packet_cells(res, kind)
                           if (c := res.cell(k, cell, split, metric)) is not None]
                    if not pts:
                        continue
                    xs = [x for x, _ in pts]
                    ax.plot(xs, [c["mean"] for _, c in pts], ls, marker=marker, ms=4, color=colour,
                            label=f"{_row_name(k)} ({kind})")
                    if kind == FRAGMENT_LOSS_KINDS[0]:
                        ax.fill_between(xs, [c["lo"] for _, c in pts], [c["hi"] for _, c in pts], color=colour,
                                        alpha=0.08, lw=0)
                alone = res.cell(k, "ego_only", split, metric)
                if alone is not None:
                    ax.axhline(alone["mean"], color=colour, ls=":", lw=1, label=f"{_row_name(k)}: ego only")
            ax.set_title(f"{SPLIT_NAME[split]}: {METRIC_NAME[metric]}")
            ax.set_xlabel("fragment loss rate")
            ax.margins(y=0.15)   # the curves' own range: on a 0-1 axis a 0.03 gain would look flat
            ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def _header(res: StudyResults) -> list[str]:
    spec, recs = res.spec, list(res.records.values())
    done = {r["run_id"] for r in recs}
    pending = [r.run_id for r in spec.runs if r.run_id not in done]
    spent = study_time(spec, res.records, reused_studies(spec))
    machines = sorted({f"{r['machine']['cpus']} CPUs, {r['machine']['platform']}, torch {r['machine']['torch']}"
                       + (", CUDA" if r["machine"]["cuda"] else "") for r in recs})
    lines = [f"# Results on the digital twin: study {spec.name} (generated)", "",
             f"Generated by `v2vlc study report {spec.name}` from the records in `{spec.records}/`; do not edit by "
             "hand. Each cell is **ours** (seed mean, ±spread (sample sd) when the row has several training seeds, "
             "[95 % bootstrap interval over scenes, then frames]) and (the paper's OPV2V number) for the same row. "
             "The twin's held-out town style plays the role of Culver City. AP: rotated-BEV IoU, VOC all-point "
             "interpolation, a global sort by score. Lossy and Ch-Lossy draw p ~ U[0,1] per CAV per frame (seeded).",
             "", *([f"{spec.description}.", ""] if spec.description else []),
             f"State: {len(done)} of {len(spec.runs)} runs finished"
             + (f" ({spent.adopted} adopted from {', '.join(f'study {s}' for s in spec.reuse)}: the same runs, "
                "trained and evaluated there; their times are not counted)" if spent.adopted else "")
             + f"; training {spent.train_wall_s / 60:.0f} min wall "
             f"({spent.train_paced_s / 60:.0f} min at each run's median epoch: the wall time also counts the study's "
             f"pauses and a shared machine), evaluation {spent.eval_s / 60:.0f} min in total"
             + (f"; the {spent.todo_estimated} runs to do with a finished run of the same cost per epoch need about "
                f"{spent.todo_s / 3600:.1f} h more" if spent.todo_estimated else "")
             + f". Machines: {'; '.join(machines) or '–'}."]
    if pending:
        lines += ["", f"Not finished yet ({len(pending)}; `v2vlc study run {spec.name}` continues): "
                  + ", ".join(f"`{p}`" for p in pending) + "."]
    return lines + [""]


def _commands(res: StudyResults) -> list[str]:
    lines = ["## Commands", "", "Data:", ""]
    lines += [f"- `v2vlc {' '.join(res.spec.split_command(s))}`" for s in res.spec.splits]
    lines += ["", "Training runs (minutes, best validation AP@0.5); every evaluation's own command is in its record:", ""]
    for r in res.records.values():
        t = r["train"]
        lines.append(f"- `{t['command']}` ({(t['seconds'] or 0) / 60:.1f} min, best val AP@0.5 {_f(t['best_val_ap_50'])})")
    return lines + [""]


def packet_lines(result: dict, figure: str | None = None) -> list[str]:
    """The offline packet-loss section from a ``v2vlc bench packet --json`` result: per split and
    loss model, AP@0.5 / AP@0.7 and the cooperation gain (AP minus the same model ego-only, 95 %
    paired interval) of every checkpoint against the fragment loss rate, and the share of its
    ideal-channel gain each keeps at 20 % Bernoulli loss."""
    lines = ["## Packet loss of the shipped checkpoints (`v2vlc bench packet`)", "",
             f"The link's packet channel offline (`v2vlc bench packet`): the features cut into {result['mtu']}-byte "
             "fragments, each lost independently (Bernoulli) or in bursts (Gilbert-Elliott, mean burst "
             f"{result['burst']:g} fragments) at the mean rate given; a feature whose header or trailer is lost is "
             "lost whole, the others arrive with their erasures marked. Cell: AP@0.5 / AP@0.7, and the gain "
             "over the same model fed only the ego's feature (AP@0.5, 95 % paired interval; \"(tie)\": it "
             "contains 0).", ""]
    if figure:
        lines += [f"![AP versus fragment loss]({figure})", ""]
    for sp in result["splits"]:
        models = sp["models"]
        names = [Path(m["checkpoint"]).stem for m in models]
        for kind in ("bernoulli", "bursty"):
            lines += [f"### {Path(sp['split']).name}, {kind} loss", "",
                      "| fragment loss | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
            for i, loss in enumerate(result["loss"]):
                cells = []
                for m in models:
                    r = m["curves"][kind][i]
                    cells.append(f"{r['ap_50']:.3f} / {r['ap_70']:.3f}<br>{_diff_text(r['gain']['ap_50'])}")
                lines.append(f"| {loss:.0%} | " + " | ".join(cells) + " |")
            lines.append("| ego only | " + " | ".join(f"{m['ego_only']['ap_50']:.3f} / {m['ego_only']['ap_70']:.3f}"
                                                     for m in models) + " |")
            lines.append("")
        kept = []
        for name, m in zip(names, models):
            c = {r["loss"]: r for r in m["curves"]["bernoulli"]}
            if 0.0 in c and 0.2 in c and c[0.0]["gain"]["ap_50"]["value"] > 0:
                share = c[0.2]["gain"]["ap_50"]["value"] / c[0.0]["gain"]["ap_50"]["value"]
                below = [f"{r['loss']:.0%} ({kind})" for kind in ("bernoulli", "bursty") for r in m["curves"][kind]
                         if r["gain"]["ap_50"]["hi"] < 0]
                kept.append(f"{name} keeps {share:.0%} of its ideal-channel gain (AP@0.5) at 20 % Bernoulli loss; "
                            + ("it is below its own ego-only output at " + ", ".join(below)
                               if below else "it is never below its own ego-only output (no interval below 0)"))
        lines += [f"{Path(sp['split']).name}: " + "; ".join(kept) + ".", ""] if kept else []
    return lines


def write_study_report(spec: StudySpec, out_md: str | Path, cooperation: str | None = None,
                       packet: str | None = None) -> Path:
    """Write the results page of a study (and its figure beside it, in figures/)."""
    out_md = Path(out_md)
    res = StudyResults(spec)
    if not res.records:
        raise ResultsFormatError(f"{spec.records}: no finished run of study {spec.name} yet (`v2vlc study run {spec.name}`)")
    lines = _header(res)
    for table in TABLES:
        lines += table_lines(res, table)
    png = out_md.parent / "figures" / f"ap_vs_loss_{spec.name}.png"
    if plot_sweep(res, png):
        lines += ["## AP versus loss probability", "", f"![AP versus p](figures/{png.name})", "",
                  "Solid: Scheme II; dotted: Scheme I; dashed: No Fusion; dash-dot: the default model fed only the "
                  "ego's feature. Bands and grey spans: 95 % intervals.", ""]
    lines += cooperation_lines(res)
    packet_png = out_md.parent / "figures" / f"packet_loss_{spec.name}.png"
    lines += study_packet_lines(res, f"figures/{packet_png.name}" if plot_packet(res, packet_png) else None)
    lines += (repair_lines(res) + choices_lines(res) + untrained_lines(res) + claims_lines(res) + targets_lines(res)
              + _commands(res))
    if cooperation:
        from .report_v1 import _cooperation_section

        lines += _cooperation_section(Path(cooperation), out_md)
    if packet:
        fig = out_md.parent / "figures" / "packet_loss.png"
        lines += packet_lines(json.loads(Path(packet).read_text()),
                              f"figures/{fig.name}" if fig.is_file() else None)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_md.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(out_md)
    return out_md
