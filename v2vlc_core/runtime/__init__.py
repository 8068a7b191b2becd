"""ROS-free core of the per-vehicle runtime; the ROS 2 nodes (ros2_ws) are thin wrappers.

CAV node:  ``CavProcessor(model, cfg, codec).process(points_sensor, cav_pose6, ego_pose6)``
           -> :class:`FeaturePayload` (fill ``msgs/FeatureMap`` from it).
Ego node:  ``EgoSession`` (:mod:`.session`): ``FeatureValidator`` (or :func:`validate_feature`) on
           every received message -> ``FrameGatherer.add_cav`` -> ``EgoProcessor.add_cav``; own
           scan -> ``EgoProcessor.own_feature`` -> ``FrameGatherer.add_ego`` ->
           ``EgoProcessor.set_ego``; ``FrameGatherer.pop_ready(now)`` -> the range rule ->
           ``EgoProcessor.finish`` -> the frame's result record.

Stamps are integer nanoseconds (:func:`stamp_to_ns`); ids are strings; time is passed in
explicitly (``now_s`` / ``now_ns``), so everything here is testable without clocks or sleeps.
"""

from .cav import (
                  CavProcessor,
                  FeaturePayload,
                  RuntimeInputError,
                  encode_pillars,
                  pillarize_test,
                  points_to_ego_frame,
)
from .ego import Detections, EgoProcessor, FrameFusion, FrameGatherer, ReadyFrame, sort_cav_ids
from .validate import (
                  REASONS,
                  FeatureFields,
                  FeatureValidator,
                  RejectCounter,
                  RejectedMessage,
                  SeqTracker,
                  stamp_to_ns,
                  validate_feature,
)

__all__ = ["CavProcessor", "FeaturePayload", "RuntimeInputError", "encode_pillars", "pillarize_test",
           "points_to_ego_frame", "Detections", "EgoProcessor", "FrameFusion", "FrameGatherer", "ReadyFrame", "sort_cav_ids",
           "REASONS", "FeatureFields", "FeatureValidator", "RejectCounter", "RejectedMessage", "SeqTracker",
           "stamp_to_ns", "validate_feature"]
