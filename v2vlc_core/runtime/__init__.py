"""ROS-free core of the per-vehicle runtime; the ROS 2 nodes (ros2_ws) are thin wrappers.

CAV node:  ``CavProcessor(model, cfg, codec).process(points_sensor, cav_pose6, ego_pose6)``
           -> :class:`FeaturePayload` (fill ``msgs/FeatureMap`` from it).
Ego node:  ``EgoSession`` (:mod:`.session`): ``FeatureValidator`` (or :func:`validate_feature`) on
           every received message -> ``FrameGatherer.add_cav`` -> ``EgoProcessor.add_cav``; own
           scan -> ``EgoProcessor.own_feature`` -> ``FrameGatherer.add_ego`` ->
           ``EgoProcessor.set_ego``; ``FrameGatherer.pop_ready(now)`` -> the range rule ->
           ``EgoProcessor.finish`` -> the frame's result record.
Replay:    :mod:`.replay` (frames, domains, pacing of ``bag_replay``); every node: :mod:`.status`.

Stamps are integer nanoseconds (:func:`stamp_to_ns`); ids are strings; time is passed in
explicitly (``now_s`` / ``now_ns``), so everything here is testable without clocks or sleeps.

The names below load on first use: the nodes that need no model (link, replay, recorder) import
``runtime.status`` / ``runtime.replay`` without paying for torch.
"""

import importlib

_HOME = {
    "cav": ["CavProcessor", "FeaturePayload", "RuntimeInputError", "encode_pillars", "pillarize_test",
            "points_to_ego_frame", "scan_feature"],
    "ego": ["Detections", "EgoProcessor", "FrameFusion", "FrameGatherer", "ReadyFrame", "sort_cav_ids"],
    "validate": ["REASONS", "FeatureFields", "FeatureValidator", "RejectCounter", "RejectedMessage", "SeqTracker",
                 "stamp_to_ns", "validate_feature"],
    "session": ["EgoFrame", "EgoSession", "box_line_list"],
}
_MODULE_OF = {name: mod for mod, names in _HOME.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    if name in _MODULE_OF:
        return getattr(importlib.import_module(f".{_MODULE_OF[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
