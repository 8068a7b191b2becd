"""Encoder stage: PointPillars pillar features, BEV scatter, backbone and shrink header -> the shared feature."""
