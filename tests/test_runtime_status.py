"""The nodes' small ROS-free rules: list parameters, status files, the topic tool's text."""

import json
from types import SimpleNamespace

import pytest
import yaml

from v2vlc_core.runtime.status import StatusFile, str_list
from v2vlc_core.runtime.topic_text import (
    feature_summary,
    rate_report,
    select_field,
    to_lines,
    to_plain,
    to_yaml,
)


def test_str_list():
    assert str_list(None) == [] and str_list("") == [] and str_list(["", "a", 3]) == ["a", "3"]
    assert str_list(7) == ["7"] and str_list("x") == ["x"]


def test_status_file(tmp_path, capsys):
    StatusFile("").write({"a": 1})   # no path: nothing written
    path = tmp_path / "s.json"
    st = StatusFile(str(path))
    st.write({"ready": False})
    assert json.loads(path.read_text()) == {"ready": False} and not (tmp_path / "s.json.tmp").exists()
    st.write({"ready": True}, every_s=3600.0)   # too soon after the last write
    assert json.loads(path.read_text()) == {"ready": False}
    st.final("X_STATS", {"b": 2, "a": 1})
    assert json.loads(path.read_text()) == {"a": 1, "b": 2}
    assert capsys.readouterr().out == 'X_STATS {"a": 1, "b": 2}\n'


class _Msg(SimpleNamespace):
    """A stand-in for a generated message: its fields in declaration order."""

    def get_fields_and_field_types(self):
        return {k: "x" for k in vars(self)}


def test_message_text():
    stamp = _Msg(sec=3, nanosec=5)
    msg = _Msg(header=_Msg(stamp=stamp, frame_id="cav_0_lidar"), ids=["1", "2"], data=bytes(20),
               pts=[_Msg(x=1.5, y=2.0)], name="a: b")
    text = "\n".join(to_lines(msg))
    # valid YAML that reads back as the message (ids stay strings, nested lists indent right)
    assert yaml.safe_load(text) == {"header": {"stamp": {"sec": 3, "nanosec": 5}, "frame_id": "cav_0_lidar"},
                                    "ids": ["1", "2"], "data": [0] * 20, "pts": [{"x": 1.5, "y": 2.0}], "name": "a: b"}
    assert yaml.safe_load("\n".join(to_lines(msg, truncate=8)))["data"] == "<sequence of 20 elements>"
    assert yaml.safe_load("\n".join(to_lines(msg, no_arr=True)))["ids"] == "<sequence of 2 elements>"
    assert select_field(to_plain(msg), "header.stamp.sec") == 3 and select_field(to_plain(msg), "pts.0.y") == 2.0
    with pytest.raises(ValueError, match="no 'nope' here"):
        select_field(to_plain(msg), "header.nope")
    fm = _Msg(sender_id="5", ego_id="0", seq=2, header=_Msg(stamp=stamp, frame_id="f"), shape=[4, 6, 8],
              dtype="float32", codec="raw", codec_params="{}", data=bytes(768), missing_ranges=[0, 10, 20, 25])
    summary = yaml.safe_load(to_yaml(feature_summary(fm)))
    assert summary["stamp"] == "3.000000005" and summary["bytes"] == 768 and summary["sender_id"] == "5"
    assert summary["missing_ranges"] == {"count": 2, "bytes": 15, "first": [[0, 10], [20, 25]]}
    assert rate_report([(0.0, 10), (0.5, 20), (1.0, 30)], "hz", 1.0).startswith("average rate: 2.000")
    assert rate_report([(0.0, 1000), (1.0, 3000)], "bw", 2.0).startswith("0.002 MB/s from 2 messages")
