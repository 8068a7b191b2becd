"""Typed node parameters (v2vlc_core.graph.params): the ``-p`` values come back from ROS with the
declared type, and the nodes declare them through the dataclasses (their source read, so no ROS is
needed)."""

import ast
import re
import typing
from dataclasses import MISSING, fields
from pathlib import Path

import pytest
import yaml

from v2vlc_core.graph.params import (
    CavParams,
    EgoParams,
    FoxgloveParams,
    LinkParams,
    RecorderParams,
    ReplayParams,
    channel_parameters,
    declaration,
    from_declared,
    render_value,
    ros_args,
)

NODES = Path(__file__).resolve().parents[1] / "ros2_ws" / "src" / "v2vlc_ros" / "v2vlc_ros"
KINDS = {LinkParams: "zenoh_link.py", CavParams: "cav_node.py", EgoParams: "ego_node.py",
         RecorderParams: "recorder.py", ReplayParams: "bag_replay.py", FoxgloveParams: "live_view.py"}


def _pairs(args):
    assert args[::2] == ["-p"] * (len(args) // 2)
    return [a.partition(":=")[::2] for a in args[1::2]]


def test_scalars_render_with_their_declared_type():
    assert render_value("1", str) == "'1'"          # an id stays a string, never an int
    assert render_value("on", str) == "'on'"        # nor a boolean
    assert render_value("it's", str) == "'it''s'"   # YAML single-quote escape
    assert render_value("", str) == "''"
    assert render_value(10, float) == "10.0"        # never an int for a float parameter
    assert render_value(0, float) == "0.0"
    assert yaml.safe_load(render_value(1e-7, float)) == pytest.approx(1e-7)
    assert render_value(3, int) == "3" and render_value(3.0, int) == "3"
    assert render_value(True, bool) == "true" and render_value(False, bool) == "false"
    for bad, kind in ((2.5, int), (True, int), (1, bool), ("true", bool), (True, float),
                      (float("nan"), float), (float("inf"), float)):
        with pytest.raises(ValueError):
            render_value(bad, kind)


def test_lists():
    assert render_value(("a", "b'c"), tuple[str, ...]) == "['a','b''c']"
    assert render_value((5, 6), tuple[int, ...]) == "[5,6]"
    # ROS cannot type an empty list: a string list becomes [''] (the nodes drop empty entries),
    # another list is left out and the node's default (none) applies
    assert render_value((), tuple[str, ...]) == "['']"
    assert render_value((), tuple[int, ...]) is None


def test_every_field_rendered_in_order_and_typed():
    p = EgoParams(vehicle_id="7", checkpoint="/m p.pt", cav_ids=("1", "2"), deadline_s=1, strict=True)
    pairs = _pairs(ros_args(p))
    assert [k for k, _ in pairs] == [f.name for f in fields(EgoParams)]
    got = {k: yaml.safe_load(v) for k, v in pairs}
    assert got["vehicle_id"] == "7" and got["cav_ids"] == ["1", "2"] and got["checkpoint"] == "/m p.pt"
    assert got["deadline_s"] == 1.0 and isinstance(got["deadline_s"], float) and got["strict"] is True
    # what ROS reads back has the annotated type for every field of every kind
    for cls in KINDS:
        required = {f.name: "1" for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING}
        hints = typing.get_type_hints(cls)
        for k, v in _pairs(ros_args(cls(**required))):
            want = hints[k]
            value = yaml.safe_load(v)
            if typing.get_origin(want) is tuple:
                assert isinstance(value, list) and all(isinstance(x, typing.get_args(want)[0]) for x in value), k
            else:
                assert type(value) is want, (cls.__name__, k, v)


def test_link_channel_flattened_under_the_links_names():
    ch = {"mode": "packet", "per": 0.2, "mtu": 1200, "value_range": "-1,1"}
    assert channel_parameters(ch) == {"channel": "packet", "per": 0.2, "mtu": 1200, "value_range": "-1,1"}
    pairs = dict(_pairs(ros_args(LinkParams(vehicle_id="1", channel=channel_parameters(ch)))))
    assert pairs["channel"] == "'packet'" and pairs["per"] == "0.2" and pairs["mtu"] == "1200"
    assert pairs["value_range"] == "'-1,1'"
    assert "mode" not in pairs and "channel" not in dict(_pairs(ros_args(LinkParams(vehicle_id="1"))))


# ---------------------------------------------------------------------------- the nodes' defaults

def _hand_declared(path: Path) -> set:
    """Names of every parameter a node file declares by hand (``dp("name", ...)`` /
    ``declare_parameter("name", ...)``)."""
    out = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if (isinstance(n, ast.Call) and getattr(n.func, "id", getattr(n.func, "attr", None)) in
                ("dp", "declare_parameter") and n.args and isinstance(n.args[0], ast.Constant)):
            out.add(n.args[0].value)
    return out


@pytest.mark.parametrize("cls", list(KINDS), ids=lambda c: c.__name__)
def test_each_node_declares_its_dataclass_and_nothing_of_it_by_hand(cls):
    """The defaults live in one place: the node declares the dataclass's parameters through
    ``declare_params(node, cls)`` and repeats none of them."""
    src = (NODES / KINDS[cls]).read_text()
    assert re.search(rf"declare_params\((self|self\.ctrl|node), {cls.__name__}\)", src)
    assert not (_hand_declared(NODES / KINDS[cls]) & {f.name for f in fields(cls)})


def test_declaration_round_trip():
    """What a node declares for a dataclass and reads back unchanged is the dataclass's defaults;
    list placeholders are dropped and ids given as integers become strings."""
    for cls in KINDS:
        decl = declaration(cls)
        assert "channel" not in decl
        for name, v in decl.items():   # ROS can type every declared default
            assert not (isinstance(v, list) and not v), name
        back = from_declared(cls, decl)
        for f in fields(cls):
            if f.default is not MISSING:
                assert getattr(back, f.name) == f.default, (cls.__name__, f.name)
    assert declaration(ReplayParams)["domains"] == [-1] and declaration(EgoParams)["cav_ids"] == [""]
    ego = from_declared(EgoParams, {**declaration(EgoParams), "vehicle_id": 3, "cav_ids": [1, "", 2],
                                    "checkpoint": "m.pt"})
    assert ego.vehicle_id == "3" and ego.cav_ids == ("1", "2") and ego.deadline_s == 0.1
    replay = from_declared(ReplayParams, {**declaration(ReplayParams), "bag": "b", "domains": [-1, 4]})
    assert replay.domains == (4,)
