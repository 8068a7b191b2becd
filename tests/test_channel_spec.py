"""The channel's one schema (channel.spec): mode lists, the p sentinel and its number form, the
value-range rule (lo < hi) and the mtu bound, applied alike by experiment configs, scenario
files, the link's parameters and the corruption itself."""

import pytest
import torch

from v2vlc_core import config
from v2vlc_core.channel import corruption, spec
from v2vlc_core.channel.packet import HEADER_SIZE
from v2vlc_core.errors import ConfigError


def test_mode_lists_nest():
    assert spec.MODEL_MODES == (spec.IDEAL, *spec.FEATURE_MODES) == ("ideal", "lossy", "ch_lossy")
    assert spec.LINK_MODES == (*spec.MODEL_MODES, "packet")
    with pytest.raises(ConfigError, match="mode"):
        corruption.corrupt_shared(torch.zeros(2, 1, 2, 2), torch.tensor([2]), "packet",
                                  generator=torch.Generator())


def test_p_sentinel_and_its_number_form():
    assert spec.DRAW_P is None
    assert spec.p_from_number(-1) is spec.DRAW_P and spec.p_from_number(-0.1) is spec.DRAW_P
    assert spec.p_from_number(0.25) == 0.25 and spec.p_from_number(0) == 0.0
    assert spec.p_to_number(spec.DRAW_P) == -1.0 and spec.p_to_number(0.5) == 0.5
    ch = spec.ChannelSpec.from_values({"mode": "lossy", "p": -1.0})
    assert ch.p is spec.DRAW_P and ch.to_values()["p"] == -1.0
    assert spec.ChannelSpec.from_values(ch.to_values()) == ch
    assert spec.check_p(0.3) == 0.3
    for bad in (1.5, -0.1, float("nan"), "x"):
        with pytest.raises(ConfigError, match="p must"):
            spec.check_p(bad, "--p")


@pytest.mark.parametrize("bad", [(1.0, 1.0), (2.0, 1.0), (0.0, float("inf")), "max", (1.0,), (True, 2.0)])
def test_value_range_needs_lo_below_hi_everywhere(bad):
    with pytest.raises(ConfigError, match="value_range"):
        spec.check_value_range(bad)
    with pytest.raises(ConfigError, match="value_range"):   # the offline corruption
        corruption.lossy(torch.zeros(1, 2, 2), 0.5, bad, torch.Generator())
    if isinstance(bad, tuple) and len(bad) == 2:
        with pytest.raises(ConfigError, match="value_range"):   # experiment configs (a YAML list)
            config.config_from_dict({"channel": {"value_range": list(bad)}})
        with pytest.raises(ConfigError, match="value_range"):   # scenario files and the link (text)
            spec.ChannelSpec.from_values({"value_range": f"{bad[0]},{bad[1]}"})


def test_value_range_forms():
    assert spec.check_value_range("auto") == "auto" and spec.check_value_range([0, 29.5]) == (0.0, 29.5)
    assert spec.value_range_from_text("0,29.5") == (0.0, 29.5)
    assert spec.value_range_to_text((0.0, 29.5)) == "0.0,29.5" and spec.value_range_to_text("auto") == "auto"
    assert spec.ChannelSpec.from_values({"mode": "lossy", "value_range": "-1,2"}).value_range == (-1.0, 2.0)
    for bad in ("3", "1,2,3", "a,b"):
        with pytest.raises(ConfigError, match="value_range"):
            spec.value_range_from_text(bad)
    assert config.config_from_dict({"channel": {"value_range": [0, 29.5]}}).channel.value_range == [0, 29.5]


def test_mtu_bounds_on_the_link_too():
    assert spec.ChannelSpec(mtu=spec.MTU_MAX).validate().mtu == 65535
    for bad in (HEADER_SIZE, spec.MTU_MAX + 1):
        with pytest.raises(spec.ChannelConfigError, match="channel.mtu must be in"):
            spec.ChannelSpec(mode="packet", mtu=bad).validate()


def test_errors_name_where_and_key():
    with pytest.raises(ConfigError, match=r"^s.yaml: channel.per must be in \[0, 1\], got 1.5$"):
        spec.ChannelSpec.from_values({"mode": "packet", "per": 1.5}, where="s.yaml: channel")
    with pytest.raises(ConfigError, match="channel.partial must be one of"):
        spec.ChannelSpec(partial="keep").validate()
    with pytest.raises(ConfigError, match="channel.loss_model must be one of"):
        spec.ChannelSpec(loss_model="markov").validate()
    with pytest.raises(ConfigError, match="channel.loss: unknown key"):
        spec.ChannelSpec.from_values({"loss": 0.1})
    assert issubclass(spec.ChannelConfigError, ValueError)   # the link node exits 2 on either


def test_keys_defaults_and_link_parameter_names():
    fields = list(spec.ChannelSpec.__dataclass_fields__)
    assert list(spec.KEYS) == fields == list(spec.DEFAULTS)
    assert all(isinstance(spec.DEFAULTS[k], t) for k, t in spec.KEYS.items())
    assert spec.DEFAULTS["mtu"] == spec.DEFAULT_MTU and spec.DEFAULTS["p"] == 0.0
    assert spec.to_link_params({"mode": "packet", "per": 0.2}) == {"channel": "packet", "per": 0.2}
    assert spec.param_name("mode") == "channel" and spec.param_name("mtu") == "mtu"


def test_parse_override():
    assert spec.parse_override("packet:per=0.2, mtu=1200") == {"mode": "packet", "per": 0.2, "mtu": 1200}
    assert spec.parse_override("lossy:p=-1") == {"mode": "lossy", "p": -1.0}
    for bad, msg in (("packet:per", "not key=value"), ("packet:mtu=abc", "not a int"),
                     ("packet:fragment_overhead=28", "unknown key")):
        with pytest.raises(ConfigError, match=msg):
            spec.parse_override(bad)
