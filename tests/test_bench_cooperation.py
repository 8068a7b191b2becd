"""bench/bench_cooperation.py: issue 11's targets are judged from the measured numbers as stated
(gain thresholds with the interval above 0, the fixed-p lower bound, the share of the ideal gain)."""

import importlib.util
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_cooperation", REPO / "bench" / "bench_cooperation.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _g(v, lo=None, hi=None):
    return {"value": v, "lo": v - 0.02 if lo is None else lo, "hi": v + 0.02 if hi is None else hi}


def _split(gain50=0.12, gain70=0.06, lossy_lo=None, worst_lo=-0.005, ideal=0.2, ref=0.25, corr3=0.85):
    sweep = []
    for i in range(11):
        p = round(0.1 * i, 1)
        v = ideal * (1 - p / 2)
        sweep.append({"p": p, "cooperation_gain": {"ap_50": _g(v, lo=worst_lo if p == 1.0 else v - 0.01),
                                                   "ap_70": _g(v / 2, lo=v / 2 - 0.01)}})
    return {"lossy": {"cooperation_gain": {"ap_50": _g(gain50, lo=lossy_lo), "ap_70": _g(gain70)}},
            "sweep": sweep, "reference": {"cooperation_gain": {"ap_50": _g(ref), "ap_70": _g(ref / 2)}},
            "repair": [{"p": 0.3, "corr_repaired": corr3, "repaired_over_zero": 0.4},
                       {"p": 0.7, "corr_repaired": 0.55, "repaired_over_zero": 0.7}]}


def test_targets_met_and_not_met():
    rows = {t: ok for t, ok, _ in bench.targets(_split())}
    assert all(rows.values()), rows
    rows = {t: ok for t, ok, _ in bench.targets(_split(gain50=0.09, worst_lo=-0.02, ref=0.4, corr3=0.7))}
    assert not rows["Lossy U[0,1] gain ap_50 >= 0.10, interval above 0"]
    assert not rows["every fixed p: AP@0.5 gain lower bound > -0.01"]
    assert not rows["ideal gain >= 70 % of Scheme I V2VAM's (ap_50)"]  # 0.2 / 0.4 = 0.5
    assert not rows["repair p=0.3: corr >= 0.8"]
    assert rows["p <= 0.3 keeps >= 70 % of the ideal gain (ap_50)"]  # 1 - 0.3 / 2 = 0.85 kept
    # a gain above the threshold whose interval reaches 0 is not a met target
    rows = {t: ok for t, ok, _ in bench.targets(_split(gain50=0.11, lossy_lo=-0.001))}
    assert not rows["Lossy U[0,1] gain ap_50 >= 0.10, interval above 0"]
