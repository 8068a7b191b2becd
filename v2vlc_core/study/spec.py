"""A study, as data: which splits to generate, which runs to train with which seeds, and how to
evaluate them (one YAML file per study, validated on load; `v2vlc_core/study/specs/`).

A run is one `v2vlc train` of one config under one scheme with one seed. Its ``init`` says where
its weights start: ``none`` (its seeded init, the paper's end-to-end schedule), ``pretrain`` (the
study's pretraining run of the same seed: the shared encoder + head every fusion run starts
from) or the key ``config__scheme`` of another run of the same seed (e.g. the default
cooperative model starts from Scheme I V2VAM). ``fusion.init`` is the default of the fusion
runs (``pretrain`` unless given: e.g. study v3's fusion runs start from Scheme I F-Cooper, which
itself starts from the pretraining). Runs keep the order of the file; every seed-0
run comes before any seed-1 run, so the tables fill in early.

``reuse`` names other studies whose finished runs this one adopts where a run is the same: same
run id and the same identity (`runner.spec_of_run`: data, splits, seeds, epochs, overrides, ...),
so that, e.g., the quick profile starts from the v2 study's committed pretraining instead of
training a weaker one of its own.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..channel.spec import DEFAULT_MTU, DRAW_P, FRAGMENT_LOSS_KINDS, PACKET, ChannelSpec, fragment_loss_spec
from ..config import resolve_config_path
from ..errors import ConfigError

SPEC_DIR = Path(__file__).resolve().parent / "specs"
SPLITS = ("train", "validate", "test", "test_heldout")
TEST_SPLITS = ("test", "test_heldout")
SPLIT_SEED_OFFSET = {"train": 0, "validate": 1, "test": 2, "test_heldout": 3}
SCHEMES = ("ideal", "lossy")
INIT_NONE, INIT_PRETRAIN = "none", "pretrain"


@dataclass(frozen=True)
class RunSpec:
    """One training run of the study (see the module docstring for ``init``)."""

    config: str
    scheme: str
    seed: int
    init: str
    freeze_encoder: bool
    epochs: int
    overrides: dict = field(default_factory=dict)  # "section.key" -> value (`v2vlc train --set`)
    tag: str = ""          # a variant of the same config and scheme (a measured design choice)
    sweep: bool = False    # also evaluated at every fixed p of the sweep
    pretrain: bool = False
    packet: bool = False   # also evaluated on the packet channel (the study's `packet` rates)
    repair: bool = False   # also its repair quality at the study's `eval.repair_p` (rows with an LCRN)
    repeat: bool = False   # also evaluated under the reference code's repeating Lossy draw (a probe)

    @property
    def key(self) -> str:
        """config__scheme[__tag]: the row a run belongs to, across seeds."""
        return f"{self.config}__{self.scheme}" + (f"__{self.tag}" if self.tag else "")

    @property
    def run_id(self) -> str:
        return f"{self.key}__s{self.seed}"


@dataclass(frozen=True)
class PacketEval:
    """The study's packet-channel evaluations: fragment loss ``rates`` (each > 0; 0 % is the
    ideal channel's evaluation), Bernoulli and bursty (mean burst ``burst`` fragments), fragments
    of ``mtu`` bytes (``channel.spec.fragment_loss_spec``)."""

    rates: tuple
    burst: float = 8.0
    mtu: int = DEFAULT_MTU

    def channel(self, kind: str, rate: float) -> ChannelSpec:
        return fragment_loss_spec(kind, rate, self.burst, self.mtu)

    def as_dict(self) -> dict:
        return {"rates": list(self.rates), "burst": self.burst, "mtu": self.mtu}


@dataclass(frozen=True)
class StudySpec:
    """A whole study (see the module docstring)."""

    name: str
    description: str
    data_root: str
    data_seed: int
    splits: dict            # split -> (scenes, frames per scene)
    out: str                # run folders (not committed)
    records: str            # run records (committed)
    max_train_frames: int
    eval_seed: int
    bootstrap: int
    sweep_p: tuple
    runs: tuple             # RunSpec, in execution order
    claims: tuple = ()      # ClaimSpec: what the report checks against the intervals
    packet: PacketEval | None = None
    targets: tuple = ()     # TargetSpec: the issues' numeric targets, checked by the report
    repair_p: tuple = (0.3, 0.7)   # the fixed Lossy p of the repair-quality evaluations
    reuse: tuple = ()       # names of studies whose identical finished runs are adopted

    def pretrain_run(self, seed: int) -> RunSpec:
        for run in self.runs:
            if run.pretrain and run.seed == seed:
                return run
        raise ConfigError(f"study {self.name}: no pretraining run for seed {seed}")

    def run_by_key(self, key: str, seed: int) -> RunSpec:
        for run in self.runs:
            if run.key == key and run.seed == seed:
                return run
        raise ConfigError(f"study {self.name}: no run {key} with seed {seed}")

    def dependency(self, run: RunSpec) -> RunSpec | None:
        """The run whose checkpoint ``run`` starts from (None for ``init: none``)."""
        if run.init == INIT_NONE:
            return None
        if run.init == INIT_PRETRAIN:
            return self.pretrain_run(run.seed)
        return self.run_by_key(run.init, run.seed)

    def has_dependants(self, run: RunSpec) -> bool:
        """True when another run starts from ``run`` (its checkpoint is kept with the records)."""
        return any(self.dependency(r) == run for r in self.runs)

    def split_command(self, split: str) -> list[str]:
        """The `v2vlc scenes generate` arguments that make one split of the study."""
        scenes, frames = self.splits[split]
        return ["scenes", "generate", "--out", self.data_root, "--split", split, "--scenes", str(scenes),
                "--frames", str(frames), "--seed", str(self.data_seed + SPLIT_SEED_OFFSET[split]), "--binary-pcd"]


METRICS = ("ap_50", "ap_70")
EXPECT = ("greater", "less")


@dataclass(frozen=True)
class ClaimSpec:
    """A claim of the discussion: row ``a``'s AP in ``cell`` is greater (or less) than row ``b``'s
    in ``b_cell``, on every split and metric listed; the report checks it with the paired bootstrap
    interval of the seed-mean difference. A cell is ``ideal``, ``lossy__U``, ``ch_lossy__U``,
    ``ego_only``, ``lossy__<p>``, ``packet_<kind>__<rate>`` or ``lossy_repeat__U``."""

    text: str
    a: str
    b: str
    cell: str
    b_cell: str
    expect: str = "greater"
    splits: tuple = TEST_SPLITS
    metrics: tuple = METRICS


def _claim(raw, i: int, keys: set, where: str) -> ClaimSpec:
    where = f"{where}.claims[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping, got {raw!r}")
    _check_keys(raw, {"text", "a", "b", "cell", "b_cell", "expect", "splits", "metrics"}, where)
    a = _need(raw, "a", str, where)
    b = raw.get("b", a)
    for row in (a, b):
        if row not in keys:
            raise ConfigError(f"{where}: no row {row!r} in the study; rows: {sorted(keys)}")
    cell = _need(raw, "cell", str, where)
    claim = ClaimSpec(text=_need(raw, "text", str, where), a=a, b=b, cell=cell, b_cell=raw.get("b_cell", cell),
                      expect=raw.get("expect", "greater"), splits=tuple(raw.get("splits", TEST_SPLITS)),
                      metrics=tuple(raw.get("metrics", METRICS)))
    if claim.expect not in EXPECT or not set(claim.splits) <= set(TEST_SPLITS) or not set(claim.metrics) <= set(METRICS):
        raise ConfigError(f"{where}: expect in {list(EXPECT)}, splits in {list(TEST_SPLITS)}, metrics in {list(METRICS)}")
    if (a, cell) == (b, claim.b_cell):
        raise ConfigError(f"{where}: compares a cell with itself")
    return claim


TARGET_KINDS = ("value", "gain", "gain_floor", "gain_ratio", "repair")
REPAIR_STATS = ("corr_repaired", "repaired_over_zero")


@dataclass(frozen=True)
class TargetSpec:
    """A numeric target of an issue, checked by the report on every split listed (seed means,
    paired 95 % intervals; a gain is a row's cell minus the same row ego-only, or with ``base``
    minus that row's ideal-channel cell, e.g. No Fusion's as in the paper's ratios):

    * ``value``: row ``a``'s AP in ``cell`` >= ``at_least``;
    * ``gain``: its gain in ``cell`` >= ``at_least``, with the interval above 0;
    * ``gain_floor``: in every one of ``cells`` the gain's lower bound >= ``at_least`` (never
      below its own ego-only output, to the tolerance given);
    * ``gain_ratio``: its gain in ``cell`` over row ``b``'s gain in ``b_cell`` >= ``at_least``
      (e.g. the share of the ideal-channel gain kept under loss);
    * ``repair``: its repair statistic ``stat`` (``corr_repaired``: correlation of the repaired
      with the clean feature; ``repaired_over_zero``: its relative L1 over the zero predictor's) at
      Lossy ``p``, seed mean, >= ``at_least`` or <= ``at_most``.
    """

    text: str
    kind: str
    a: str
    at_least: float
    cell: str = "ideal"
    cells: tuple = ()
    b: str = ""
    b_cell: str = "ideal"
    splits: tuple = TEST_SPLITS
    metric: str = "ap_50"
    stat: str = ""
    p: float = 0.0
    at_most: float | None = None
    base: str = ""          # a row key: gains against its ideal cell instead of the same row ego-only


def _target(raw, i: int, keys: set, where: str) -> TargetSpec:
    where = f"{where}.targets[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping, got {raw!r}")
    _check_keys(raw, {"text", "kind", "a", "at_least", "at_most", "cell", "cells", "b", "b_cell", "splits", "metric",
                      "stat", "p", "base"}, where)
    kind = _need(raw, "kind", str, where)
    if kind not in TARGET_KINDS:
        raise ConfigError(f"{where}.kind: one of {list(TARGET_KINDS)}, got {kind!r}")
    a = _need(raw, "a", str, where)
    b = raw.get("b", a)
    base = raw.get("base", "")
    if base and kind not in ("gain", "gain_floor", "gain_ratio"):
        raise ConfigError(f"{where}.base: only for the gain targets, not {kind!r}")
    for row in (a, b) + ((base,) if base else ()):
        if row not in keys:
            raise ConfigError(f"{where}: no row {row!r} in the study; rows: {sorted(keys)}")
    bound, most = raw.get("at_least"), raw.get("at_most")
    if kind == "repair" and (bound is None) == (most is None):
        raise ConfigError(f"{where}: a repair target takes one of at_least / at_most")
    for name, v in (("at_least", bound), ("at_most", most)):
        if (v is not None or (name == "at_least" and kind != "repair")) and (
                not isinstance(v, (int, float)) or isinstance(v, bool)):
            raise ConfigError(f"{where}.{name}: a number, got {v!r}")
    if kind == "repair" and (raw.get("stat") not in REPAIR_STATS or not isinstance(raw.get("p"), (int, float))):
        raise ConfigError(f"{where}: a repair target needs stat in {list(REPAIR_STATS)} and a Lossy p")
    cells = raw.get("cells", [])
    if kind == "gain_floor" and (not isinstance(cells, list) or not cells or not all(isinstance(c, str) for c in cells)):
        raise ConfigError(f"{where}.cells: gain_floor needs a list of cells, got {cells!r}")
    target = TargetSpec(text=_need(raw, "text", str, where), kind=kind, a=a,
                        at_least=float("-inf") if bound is None else float(bound),
                        at_most=None if most is None else float(most), stat=raw.get("stat", ""),
                        p=float(raw.get("p", 0.0)),
                        cell=raw.get("cell", "ideal"), cells=tuple(cells), b=b, b_cell=raw.get("b_cell", "ideal"),
                        splits=tuple(raw.get("splits", TEST_SPLITS)), metric=raw.get("metric", "ap_50"),
                        base=base)
    if not set(target.splits) <= set(TEST_SPLITS) or target.metric not in METRICS:
        raise ConfigError(f"{where}: splits in {list(TEST_SPLITS)}, metric in {list(METRICS)}")
    return target


def _need(raw: dict, key: str, kind, where: str):
    if key not in raw:
        raise ConfigError(f"{where}: missing key {key!r}")
    value = raw[key]
    if kind is int and isinstance(value, bool) or not isinstance(value, kind):
        raise ConfigError(f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _check_keys(raw: dict, allowed: set, where: str) -> None:
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _overrides(raw, where: str) -> dict:
    raw = raw or {}
    if not isinstance(raw, dict) or not all(isinstance(k, str) and k.count(".") == 1 for k in raw):
        raise ConfigError(f"{where}: expected a mapping of 'section.key: value', got {raw!r}")
    return dict(raw)


_RUN_KEYS = {"config", "scheme", "seeds", "init", "freeze_encoder", "epochs", "set", "tag", "sweep", "packet",
             "repair", "repeat"}


def _expand_run(raw: dict, defaults: dict, seeds: list[int], where: str, pretrain: bool) -> list[RunSpec]:
    """One `runs:` entry -> a RunSpec per seed."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping, got {raw!r}")
    _check_keys(raw, _RUN_KEYS, where)
    config = _need(raw, "config", str, where)
    resolve_config_path(config)  # a missing config fails here, not hours into the study
    scheme = raw.get("scheme", "ideal")
    if scheme not in SCHEMES:
        raise ConfigError(f"{where}.scheme: must be one of {list(SCHEMES)}, got {scheme!r}")
    run_seeds = raw.get("seeds", "first")
    if run_seeds == "all":
        run_seeds = seeds
    elif run_seeds == "first":
        run_seeds = seeds[:1]
    if not isinstance(run_seeds, list) or not run_seeds or not all(isinstance(s, int) for s in run_seeds):
        raise ConfigError(f"{where}.seeds: 'all', 'first' or a list of ints, got {raw.get('seeds')!r}")
    epochs = raw.get("epochs", defaults["epochs"])
    init = raw.get("init", defaults["init"])
    # 0 epochs: the init run's weights as they are, then only the post-training steps (v2vlc train)
    if not isinstance(epochs, int) or isinstance(epochs, bool) or epochs < (0 if init != INIT_NONE else 1):
        raise ConfigError(f"{where}.epochs: must be an int >= 1 (or 0 with an init run), got {epochs!r}")
    freeze = raw.get("freeze_encoder", defaults["freeze_encoder"] and init != INIT_NONE)
    if not isinstance(freeze, bool) or (freeze and init == INIT_NONE):
        raise ConfigError(f"{where}.freeze_encoder: a bool, and only with an init checkpoint, got {freeze!r}")
    tag = raw.get("tag", "")
    if not isinstance(tag, str) or "__" in tag:
        raise ConfigError(f"{where}.tag: a string without '__', got {tag!r}")
    overrides = {**defaults["set"], **_overrides(raw.get("set"), f"{where}.set")}
    return [RunSpec(config=config, scheme=scheme, seed=s, init=init, freeze_encoder=freeze, epochs=epochs,
                    overrides=overrides, tag=tag, sweep=bool(raw.get("sweep", False)), pretrain=pretrain,
                    packet=bool(raw.get("packet", False)), repair=bool(raw.get("repair", False)),
                    repeat=bool(raw.get("repeat", False)))
            for s in run_seeds]


def _order(runs: list[RunSpec]) -> tuple:
    """Seed 0 of everything first, then seed 1, ...; the file's order within a seed."""
    by_seed = sorted({r.seed for r in runs})
    return tuple(r for s in by_seed for r in runs if r.seed == s)


def _check_runs(spec: StudySpec) -> None:
    seen = set()
    for run in spec.runs:
        if run.run_id in seen:
            raise ConfigError(f"study {spec.name}: run {run.run_id} listed twice (give one a tag)")
        seen.add(run.run_id)
    for run in spec.runs:
        dep = spec.dependency(run)
        if dep == run:
            raise ConfigError(f"study {spec.name}: {run.run_id} starts from itself (the fusion runs' default "
                              "init: give it `init: pretrain`)")
        if dep is not None and spec.runs.index(dep) > spec.runs.index(run):
            raise ConfigError(f"study {spec.name}: {run.run_id} starts from {dep.run_id}, listed after it")


def _reuse(raw, name, where: str) -> tuple:
    if raw is None:
        return ()
    if not isinstance(raw, list) or not all(isinstance(r, str) for r in raw):
        raise ConfigError(f"{where}.reuse: a list of study names, got {raw!r}")
    for other in raw:
        if other == name:
            raise ConfigError(f"{where}.reuse: a study cannot reuse itself ({other!r})")
        resolve_spec_path(other)   # a clear error now, not when the first run looks for it
    return tuple(raw)


def _splits(raw, where: str) -> dict:
    if not isinstance(raw, dict) or set(raw) != set(SPLITS):
        raise ConfigError(f"{where}: needs exactly the splits {list(SPLITS)}, got {raw!r}")
    out = {}
    for split, v in raw.items():
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and x >= 1 for x in v)):
            raise ConfigError(f"{where}.{split}: expected [scenes, frames per scene] (ints >= 1), got {v!r}")
        out[split] = tuple(v)
    return out


def _packet_eval(raw, where: str) -> PacketEval | None:
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping {{rates, burst, mtu}}, got {raw!r}")
    _check_keys(raw, {"rates", "burst", "mtu"}, where)
    rates = _need(raw, "rates", list, where)
    if not rates or not all(isinstance(r, (int, float)) and not isinstance(r, bool) and 0 < r < 1 for r in rates):
        raise ConfigError(f"{where}.rates: fragment loss rates in (0, 1) (0 % is the ideal evaluation), got {rates!r}")
    out = PacketEval(rates=tuple(float(r) for r in rates), burst=float(raw.get("burst", 8.0)),
                     mtu=int(raw.get("mtu", DEFAULT_MTU)))
    try:
        out.channel(FRAGMENT_LOSS_KINDS[-1], out.rates[0])
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    return out


def spec_from_dict(raw: dict, where: str = "study") -> StudySpec:
    """Validate a study mapping (the YAML's content) into a StudySpec."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: top level must be a mapping")
    _check_keys(raw, {"name", "description", "data", "out", "records", "seeds", "pretrain", "fusion", "eval",
                      "packet", "runs", "claims", "targets", "reuse"}, where)
    data = _need(raw, "data", dict, where)
    _check_keys(data, {"root", "seed", "splits", "max_train_frames"}, f"{where}.data")
    seeds = _need(raw, "seeds", list, where)
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds) or len(set(seeds)) < len(seeds):
        raise ConfigError(f"{where}.seeds: a list of distinct ints, got {seeds!r}")
    pre = _need(raw, "pretrain", dict, where)
    fusion = _need(raw, "fusion", dict, where)
    _check_keys(fusion, {"epochs", "set", "freeze_encoder", "init"}, f"{where}.fusion")
    fusion_init = fusion.get("init", INIT_PRETRAIN)
    if not isinstance(fusion_init, str) or fusion_init == INIT_NONE:
        raise ConfigError(f"{where}.fusion.init: {INIT_PRETRAIN!r} or the key of a run, got {fusion_init!r}")
    fusion_defaults = {"epochs": fusion.get("epochs", 10), "set": _overrides(fusion.get("set"), f"{where}.fusion.set"),
                       "init": fusion_init, "freeze_encoder": bool(fusion.get("freeze_encoder", True))}
    pre_defaults = {"epochs": 10, "set": {}, "init": INIT_NONE, "freeze_encoder": False}
    runs = _expand_run({"seeds": "all", **pre}, pre_defaults, seeds, f"{where}.pretrain", pretrain=True)
    for i, entry in enumerate(_need(raw, "runs", list, where)):
        runs += _expand_run(entry, fusion_defaults, seeds, f"{where}.runs[{i}]", pretrain=False)
    ev = raw.get("eval", {}) or {}
    _check_keys(ev, {"seed", "bootstrap", "sweep_p", "repair_p"}, f"{where}.eval")
    repair_p = ev.get("repair_p", [0.3, 0.7])
    if not isinstance(repair_p, list) or not repair_p or not all(
            isinstance(p, (int, float)) and not isinstance(p, bool) and 0 < p <= 1 for p in repair_p):
        raise ConfigError(f"{where}.eval.repair_p: a list of probabilities in (0, 1], got {repair_p!r}")
    sweep = ev.get("sweep_p", [round(0.1 * i, 1) for i in range(11)])
    if not isinstance(sweep, list) or not all(isinstance(p, (int, float)) and 0 <= p <= 1 for p in sweep):
        raise ConfigError(f"{where}.eval.sweep_p: a list of probabilities in [0, 1], got {sweep!r}")
    bootstrap = ev.get("bootstrap", 1000)
    if not isinstance(bootstrap, int) or bootstrap < 1:
        raise ConfigError(f"{where}.eval.bootstrap: an int >= 1, got {bootstrap!r}")
    max_train = data.get("max_train_frames", 0)
    if not isinstance(max_train, int) or max_train < 0:
        raise ConfigError(f"{where}.data.max_train_frames: an int >= 0, got {max_train!r}")
    spec = StudySpec(
        name=_need(raw, "name", str, where), description=str(raw.get("description", "")),
        data_root=_need(data, "root", str, f"{where}.data"), data_seed=_need(data, "seed", int, f"{where}.data"),
        splits=_splits(data.get("splits"), f"{where}.data.splits"), out=_need(raw, "out", str, where),
        records=_need(raw, "records", str, where), max_train_frames=max_train,
        eval_seed=int(ev.get("seed", 0)), bootstrap=bootstrap, sweep_p=tuple(float(p) for p in sweep),
        runs=_order(runs), packet=_packet_eval(raw.get("packet"), f"{where}.packet"),
        repair_p=tuple(float(p) for p in repair_p), reuse=_reuse(raw.get("reuse"), raw.get("name"), where))
    _check_runs(spec)
    if spec.packet is None and any(r.packet for r in spec.runs):
        raise ConfigError(f"{where}: runs with `packet: true` need the study's `packet` section (the rates)")
    keys = {r.key for r in spec.runs}
    claims = tuple(_claim(c, i, keys, where) for i, c in enumerate(raw.get("claims") or []))
    targets = tuple(_target(t, i, keys, where) for i, t in enumerate(raw.get("targets") or []))
    return dataclasses.replace(spec, claims=claims, targets=targets)


def resolve_spec_path(name_or_path: str | Path) -> Path:
    """A study spec given by path, or by the name of a file in `v2vlc_core/study/specs/`."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    candidate = SPEC_DIR / f"{p}.yaml"
    if candidate.is_file():
        return candidate
    known = sorted(q.stem for q in SPEC_DIR.glob("*.yaml"))
    raise ConfigError(f"study {name_or_path!s} not found (a path, or one of {known})")


def load_spec(name_or_path: str | Path) -> StudySpec:
    """Load and validate a study spec (a path or a packaged study name, e.g. ``v2``, ``quick``)."""
    path = resolve_spec_path(name_or_path)
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from err
    return spec_from_dict(raw, where=str(path))


def eval_jobs(spec: StudySpec, run: RunSpec) -> list[tuple[str, str, float | None, bool]]:
    """(split, channel, p, ego_only) of every evaluation of a run: each channel of the paper on both
    test splits, the same model ego-only (for fusion runs: the cooperation control), with
    ``run.sweep`` every fixed p of the sweep on the test split (p None: p ~ U[0,1] per CAV), and
    with ``run.packet`` each of the study's fragment loss rates, Bernoulli and bursty, on both
    test splits (channel ``packet_<kind>``, p the rate), and with ``run.repeat`` the reference
    code's repeating Lossy draw (``lossy_repeat``) on both test splits."""
    from ..channel.spec import LOSSY_REPEAT, MODEL_MODES

    jobs = [(split, ch, None, False) for split in TEST_SPLITS for ch in MODEL_MODES]
    if not run.pretrain:
        jobs += [(split, "ideal", None, True) for split in TEST_SPLITS]
    if run.sweep:
        jobs += [("test", "lossy", p, False) for p in spec.sweep_p]
    if run.packet:
        jobs += [(split, packet_channel(kind), rate, False) for split in TEST_SPLITS
                 for kind in FRAGMENT_LOSS_KINDS for rate in spec.packet.rates]
    if run.repeat:
        jobs += [(split, LOSSY_REPEAT, None, False) for split in TEST_SPLITS]
    return jobs


def packet_channel(kind: str) -> str:
    """The channel name of a packet evaluation in a record (``packet_bernoulli``, ``packet_bursty``)."""
    return f"{PACKET}_{kind}"


def inference_job(spec: StudySpec, channel: str, p, ego_only: bool) -> tuple:
    """One evaluation as a job of ``eval.evaluate.run_inference_jobs``: a packet evaluation gets its
    own packet ``ChannelSpec`` (the rate is its mean fragment loss, not a Lossy p)."""
    kind = channel[len(PACKET) + 1:] if channel.startswith(f"{PACKET}_") else None
    if kind is None:
        return channel, p, ego_only
    return PACKET, None, ego_only, spec.packet.channel(kind, p)


def job_tag(split: str, channel: str, p, ego_only: bool) -> str:
    """The name of one evaluation inside a run record."""
    if ego_only:
        return f"{split}__ego_only"
    if channel == "ideal":
        return f"{split}__ideal"
    return f"{split}__{channel}__{'U' if p is None or p is DRAW_P else p}"
