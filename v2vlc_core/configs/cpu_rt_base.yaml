# CPU real-time scale: the runtime graph's default (3 vehicles' nodes on one 2-core machine at
# 10 Hz). cpu_base.yaml with every width halved (same grid, layers, anchors and recipe): about a
# quarter of the convolution work, so a frame's compute for 3 agents drops from ~160 to ~85 ms
# (measured, one thread each, bench/bench_runtime.py floor lines). Shared tensor: 32 x 24 x 48.
# The study's tables use cpu_base.yaml; this scale trades some AP for latency.
base: cpu_base.yaml
name: cpu_rt_base
description: "PointPillars at CPU real-time scale (half widths), no fusion (family base)"
backbone:
  vfe_filters: 16
  num_filters: [16, 32, 32]
  num_upsample_filters: [24, 24, 24]
  shrink_channels: 32
lcrn: {base_channels: 16}
# A step costs a quarter of cpu_base's, so twice the epochs in less wall time: at 14 epochs this
# scale still underfits (detection loss 0.31 vs 0.20 for cpu_base; test AP@0.5 Lossy 0.39).
train: {epochs: 28, lr_step_epochs: 20}
