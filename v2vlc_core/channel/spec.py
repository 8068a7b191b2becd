"""The channel's one schema: its modes, loss models, options, value ranges and the p sentinel,
and the checks of every channel parameter (experiment configs, scenario files and ``v2vlc up
--channel``, the V2V link's ROS parameters, offline eval all use these).

Modes:

* ``ideal``    - nothing changes.
* ``lossy`` / ``ch_lossy`` - the paper's corruption of the shared feature (``corruption``):
  every element, or ``floor(p*C)`` whole channels, replaced by uniform noise over
  ``value_range``. Offline on the model's non-ego features, on the link on the decoded tensor.
* ``lossy_repeat`` - offline only: Lossy as the authors' reference code draws it (one p per
  call, the same mask and noise at every call; :data:`LOSSY_REPEAT`).
* ``packet``   - the serialized message is cut into ``mtu``-byte fragments lost per
  ``loss_model`` and reassembled (``packet``, ``link``); ``envelope_copies: 2`` sends the
  fragments of its envelope (what a receiver cannot parse it without) twice.

p: a loss probability in [0, 1] or :data:`DRAW_P` (None), which draws p ~ U[0, 1] per CAV
feature (offline) or per message (link) - the paper's test. Scenario files, ``--channel`` and the
link's ROS parameter carry p as a number where negative means :data:`DRAW_P`;
:func:`p_from_number` / :func:`p_to_number` are the only conversions.

value_range: ``"auto"`` (each transmitted feature's own min/max) or a finite ``(lo, hi)`` with
``lo < hi`` (uniform noise over a single value means nothing). Experiment configs give the pair
as a YAML list, scenario files and the link as the text ``"lo,hi"``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from v2vlc_core.channel.wire import DEFAULT_MTU, HEADER_SIZE, MTU_MAX  # noqa: F401 - part of the schema
from v2vlc_core.errors import ConfigError

IDEAL, LOSSY, CH_LOSSY, PACKET = "ideal", "lossy", "ch_lossy", "packet"
FEATURE_MODES = (LOSSY, CH_LOSSY)        # the paper's corruptions of the feature tensor
MODEL_MODES = (IDEAL, *FEATURE_MODES)    # what the offline model applies (train, eval)
LINK_MODES = (*MODEL_MODES, PACKET)      # what the V2V link applies
# training only: each CAV feature through Lossy or through the packet channel, drawn per feature
# (a model fine-tuned on packet loss alone forgets Lossy: README, study v2)
MIXED = "mixed"
# offline only (train, eval): the authors' reference code's Lossy, a probe of why the paper's
# Scheme II baselines hold up (shared/notes/paper-vs-reference-code.md). Its generator is re-seeded
# with REPEAT_SEED on every call, so the call's one p, its mask and its noise are the same at every
# training step and every test frame
LOSSY_REPEAT = "lossy_repeat"
REPEAT_SEED = 0
OFFLINE_MODES = (*LINK_MODES, LOSSY_REPEAT)   # what `v2vlc eval --channel` takes
LOSS_MODELS = ("bernoulli", "gilbert_elliott")
PARTIAL_OPTIONS = ("deliver", "drop")    # a packet-channel message with lost fragments
AUTO = "auto"
DRAW_P = None                            # p ~ U[0, 1] per CAV feature / per message
# the training curriculum's intact draw (channel.train_ideal_unit): per CAV feature, or per frame
# (every CAV of the frame intact together, as on the ideal channel at test time)
IDEAL_UNITS = ("cav", "frame")
DRAW_P_LABEL = "U[0,1]"                  # how results records write DRAW_P
# the link's ROS parameter name of a key where it differs (the node already has a "mode"-free
# namespace and the supervisor has always called it "channel")
_PARAM_NAMES = {"mode": "channel"}


class ChannelConfigError(ConfigError, ValueError):
    """A channel parameter is out of range or unknown (the message names it)."""


def p_label(p):
    """A results record's ``p``: :data:`DRAW_P_LABEL` for DRAW_P (or that label read back), else the float."""
    return DRAW_P_LABEL if p is DRAW_P or p == DRAW_P_LABEL else float(p)


def p_from_number(p: float) -> float | None:
    """p as scenario files and the link's parameter carry it -> p, or :data:`DRAW_P` if negative."""
    return DRAW_P if p is None or float(p) < 0 else float(p)


def p_to_number(p: float | None) -> float:
    """Inverse of :func:`p_from_number`: :data:`DRAW_P` -> -1.0."""
    return -1.0 if p is DRAW_P else float(p)


def check_p(p, where: str = "p") -> float:
    """A fixed loss probability as a float in [0, 1]; :class:`ChannelConfigError` otherwise."""
    try:
        pf = float(p)
    except (TypeError, ValueError) as exc:
        raise ChannelConfigError(f"{where}: p must be a number in [0, 1], got {p!r}") from exc
    if not (0.0 <= pf <= 1.0) or math.isnan(pf):
        raise ChannelConfigError(f"{where}: p must be in [0, 1], got {pf}")
    return pf


def check_value_range(value, where: str = "value_range"):
    """``"auto"`` or a pair of finite numbers with lo < hi -> ``"auto"`` or ``(lo, hi)`` floats."""
    if isinstance(value, str):
        if value != AUTO:
            raise ChannelConfigError(f"{where}: value_range must be 'auto' or (lo, hi), got {value!r}")
        return AUTO
    try:
        if isinstance(value, bool) or len(value) != 2 or any(isinstance(v, bool | str) for v in value):
            raise TypeError(value)
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ChannelConfigError(f"{where}: value_range must be 'auto' or (lo, hi), got {value!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ChannelConfigError(f"{where}: value_range needs finite lo < hi, got ({lo}, {hi})")
    return lo, hi


def value_range_from_text(text: str, where: str = "value_range"):
    """The text form of scenario files and the link: ``"auto"`` or ``"lo,hi"``."""
    if text == AUTO:
        return AUTO
    try:
        pair = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        pair = None
    if pair is None or len(pair) != 2:
        raise ChannelConfigError(f"{where}: value_range must be 'auto' or 'lo,hi', got {text!r}")
    return check_value_range(pair, where)


def value_range_to_text(value) -> str:
    """Inverse of :func:`value_range_from_text`."""
    return AUTO if value == AUTO else f"{value[0]!r},{value[1]!r}"


@dataclass(frozen=True)
class ChannelSpec:
    """One V2V channel (a scenario's ``channel``, the link's receive side); see the module docstring.

    The fields are the keys of scenario files and ``--channel`` (:data:`KEYS`, same types and
    defaults, except ``p`` and ``value_range`` which hold the parsed forms)."""

    mode: str = IDEAL
    p: float | None = 0.0                # lossy / ch_lossy; DRAW_P: p ~ U[0,1] per message
    value_range: str | tuple = AUTO      # "auto" or (lo, hi)
    # packet
    loss_model: str = "bernoulli"
    per: float = 0.0                     # Bernoulli fragment loss probability
    ge_p: float = 0.0                    # P(good -> bad) per fragment
    ge_r: float = 1.0                    # P(bad -> good) per fragment
    ge_k: float = 1.0                    # P(fragment survives | good)
    ge_h: float = 0.0                    # P(fragment survives | bad)
    mtu: int = DEFAULT_MTU               # bytes per fragment, the core's header included
    partial: str = "deliver"             # "deliver" (missing_ranges marked) | "drop"
    envelope_copies: int = 2             # 1 | 2: the fragments of a message's envelope sent twice
    # timing
    delay_ms: float = 0.0
    bandwidth_mbps: float = 0.0          # 0 = unlimited
    max_backlog_s: float = 2.0
    seed: int = 0

    def validate(self, where: str = "channel") -> ChannelSpec:
        """Raise :class:`ChannelConfigError` naming the first bad key (``<where>.<key>``); return self."""
        if self.mode not in LINK_MODES:
            raise ChannelConfigError(f"{where}.mode must be one of {LINK_MODES}, got {self.mode!r}")
        for name in ("per", "ge_p", "ge_r", "ge_k", "ge_h"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ChannelConfigError(f"{where}.{name} must be in [0, 1], got {v}")
        if self.p is not DRAW_P and float(self.p) > 1.0:
            raise ChannelConfigError(f"{where}.p must be <= 1 (negative: U[0,1]), got {self.p}")
        if self.p is not DRAW_P and not float(self.p) >= 0.0:
            raise ChannelConfigError(f"{where}.p must be in [0, 1] or DRAW_P (None), got {self.p}")
        if self.loss_model not in LOSS_MODELS:
            raise ChannelConfigError(f"{where}.loss_model must be one of {LOSS_MODELS}, got {self.loss_model!r}")
        if self.partial not in PARTIAL_OPTIONS:
            raise ChannelConfigError(f"{where}.partial must be one of {PARTIAL_OPTIONS}, got {self.partial!r}")
        if self.envelope_copies not in (1, 2):
            raise ChannelConfigError(f"{where}.envelope_copies must be 1 or 2, got {self.envelope_copies!r}")
        if not HEADER_SIZE < self.mtu <= MTU_MAX:
            raise ChannelConfigError(f"{where}.mtu must be in ({HEADER_SIZE}, {MTU_MAX}] bytes (fragment "
                                     f"header included), got {self.mtu}")
        for name in ("delay_ms", "bandwidth_mbps", "max_backlog_s"):
            if float(getattr(self, name)) < 0:
                raise ChannelConfigError(f"{where}.{name} must be >= 0, got {getattr(self, name)}")
        check_value_range(self.value_range, f"{where}.value_range")
        return self

    @classmethod
    def from_values(cls, values: dict, where: str = "channel") -> ChannelSpec:
        """A channel dict in the :data:`KEYS` form (p a number, value_range text) -> validated spec."""
        unknown = sorted(set(values) - set(KEYS))
        if unknown:
            raise ChannelConfigError(f"{where}.{unknown[0]}: unknown key; allowed: {', '.join(sorted(KEYS))}")
        kw = dict(values)
        if "p" in kw:
            kw["p"] = p_from_number(kw["p"])
        if "value_range" in kw:
            kw["value_range"] = value_range_from_text(kw["value_range"], f"{where}.value_range")
        return cls(**kw).validate(where)

    def to_values(self) -> dict:
        """Inverse of :meth:`from_values` (every key)."""
        out = dataclasses.asdict(self)
        out.update(p=p_to_number(self.p), value_range=value_range_to_text(self.value_range))
        return out


FRAGMENT_LOSS_KINDS = ("bernoulli", "bursty")


def fragment_loss_spec(kind: str, loss: float, burst: float = 8.0, mtu: int = DEFAULT_MTU) -> ChannelSpec:
    """The packet channel with mean fragment loss rate ``loss``: ``"bernoulli"`` (each fragment
    lost independently) or ``"bursty"`` (Gilbert-Elliott whose bad state loses every fragment and
    lasts ``burst`` fragments on average; its good state loses none, so the stationary share of
    the bad state is ``loss``). The one definition of the offline loss curves (`v2vlc bench
    packet`, the study's packet evaluations)."""
    if kind not in FRAGMENT_LOSS_KINDS:
        raise ChannelConfigError(f"fragment loss kind must be one of {FRAGMENT_LOSS_KINDS}, got {kind!r}")
    if not 0.0 <= loss < 1.0 or burst < 1.0:
        raise ChannelConfigError(f"fragment loss: rate in [0, 1) and mean burst >= 1 fragment, got {loss}, {burst}")
    if kind == "bernoulli" or loss == 0.0:
        return ChannelSpec(mode=PACKET, per=loss, mtu=mtu).validate("fragment loss")
    r = 1.0 / burst
    return ChannelSpec(mode=PACKET, loss_model="gilbert_elliott", ge_p=min(1.0, loss * r / (1.0 - loss)),
                       ge_r=r, ge_k=1.0, ge_h=0.0, mtu=mtu).validate("fragment loss")


# the channel keys of scenario files, --channel and the link's parameters, and their types
KEYS: dict[str, type] = {"mode": str, "p": float, "value_range": str, **{
    f.name: type(f.default) for f in dataclasses.fields(ChannelSpec) if f.name not in ("mode", "p", "value_range")}}
DEFAULTS: dict = ChannelSpec().to_values()


def param_name(key: str) -> str:
    """The link's ROS parameter of a channel key (``mode`` is the parameter ``channel``)."""
    return _PARAM_NAMES.get(key, key)


def to_link_params(values: dict) -> dict:
    """A channel dict (:data:`KEYS` form) -> the link node's parameters."""
    return {param_name(k): v for k, v in values.items()}


def parse_override(text: str, where: str = "--channel") -> dict:
    """``--channel`` text: ``MODE`` or ``MODE:key=value,key=value`` -> a channel dict (typed, unchecked)."""
    mode, _, rest = text.partition(":")
    out: dict = {"mode": mode.strip()}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        k, eq, v = item.partition("=")
        if not eq:
            raise ChannelConfigError(f"{where}: {item!r} is not key=value")
        k = k.strip()
        if k not in KEYS:
            raise ChannelConfigError(f"{where}: unknown key {k!r}; allowed: {', '.join(sorted(KEYS))}")
        try:
            out[k] = KEYS[k](v) if KEYS[k] is not str else v
        except ValueError:
            raise ChannelConfigError(f"{where}: {k}={v!r} is not a {KEYS[k].__name__}") from None
    return out


def override_text(channel: ChannelSpec) -> str:
    """The ``--channel`` text of a spec, its non-default keys only (:func:`parse_override` reads it back)."""
    values = channel.to_values()
    keys = [k for k in KEYS if k != "mode" and values[k] != DEFAULTS[k]]
    return channel.mode + (":" + ",".join(f"{k}={values[k]!r}" if isinstance(values[k], float) else f"{k}={values[k]}"
                                          for k in keys) if keys else "")


def parse_train_channel(text: str, where: str = "channel.train_channel") -> tuple[str, float | None, ChannelSpec | None]:
    """A training channel in the ``--channel`` syntax -> (mode, p, packet spec).

    ``MODE`` alone is the scheme's draw (Scheme II: p ~ U[0,1] per CAV feature; packet: per ~
    U[0, channel.train_per_max]); ``lossy:p=0.3`` trains at that fixed p and ``packet:per=0.1,mtu=1200``
    at that fixed fragment loss, exactly as ``v2vlc eval --channel`` evaluates the same text."""
    values = parse_override(text, where)
    mode = values["mode"]
    if mode not in (IDEAL, *FEATURE_MODES, PACKET):
        raise ChannelConfigError(f"{where}: mode must be one of {[IDEAL, *FEATURE_MODES, PACKET]}, got {mode!r}")
    # what a training channel may set; the other keys are timing / link behaviour
    allowed = {"p"} if mode in FEATURE_MODES else {"per", "mtu"} if mode == PACKET else set()
    extra = sorted(set(values) - {"mode"} - allowed)
    if extra:
        raise ChannelConfigError(f"{where}: key(s) {extra} do not apply to training under {mode!r}"
                                 f"{'; allowed: ' + ', '.join(sorted(allowed)) if allowed else ''}")
    p = p_from_number(values["p"]) if "p" in values else DRAW_P
    if p is not DRAW_P:
        check_p(p, f"{where}.p")
    packet = ChannelSpec.from_values(values, where) if mode == PACKET and "per" in values else None
    return mode, p, packet

