# CPU scale: the embedded default for the digital twin (2 cores, no GPU). Same architecture as
# paper_base.yaml; only the numbers differ (0.6 m pillars over +-57.6 x +-28.8 m, fewer layers and filters).
# Shared tensor: 64 x 24 x 48 at stride 4 of the 192 x 96 pillar grid (0.6 m pillars).
name: cpu_base
description: "PointPillars at CPU scale, no fusion (family base)"
data: {max_cav: 5, comm_range: 70.0, eval_range: [-57.6, -28.8, 57.6, 28.8]}
pillars:
  lidar_range: [-57.6, -28.8, -3.0, 57.6, 28.8, 1.0]
  voxel_size: [0.6, 0.6, 4.0]
  max_points_per_pillar: 16
  max_pillars_train: 12000
  max_pillars_test: 16000
backbone:
  vfe_filters: 32
  layer_nums: [1, 2, 2]
  layer_strides: [2, 2, 2]
  num_filters: [32, 64, 64]
  upsample_strides: [1, 2, 4]
  num_upsample_filters: [48, 48, 48]
  shrink_channels: 64
  shrink_stride: 2
# V2VAM's F pools over 1 cell here: the paper's 3x3 window spans 4.8 m at its 1.6 m cells, ours would
# span 7.2 m at 2.4 m cells, more than a car and the gap between parked cars (measured on the twin,
# Scheme I, det loss after 2 epochs: 1.03 with 1x1, 1.36 with 3x3; No Fusion 1.20).
fusion: {method: none, uncertainty: false, pool_kernel: 1}
lcrn: {enabled: false, kernel_size: 5, base_channels: 32, uncertainty: true}
# Anchors sized to the twin's cars; positives from IoU 0.45 because the 2.4 m anchor spacing of
# the stride-4 grid at 0.6 m pillars leaves most cars without any anchor above 0.6 (measured).
head: {anchor_size: [4.6, 1.9, 1.6], anchor_yaws_deg: [0.0, 90.0], anchor_z: -1.0, pos_iou: 0.45, neg_iou: 0.3}
loss: {cls_weight: 1.0, reg_weight: 2.0, focal_alpha: 0.25, focal_gamma: 2.0, smooth_l1_beta: 0.1111111111, det_weight: 1.0, repair_weight: 0.1}
channel: {train_mode: lossy, value_range: auto}
train: {epochs: 14, batch_size: 2, lr: 0.001, weight_decay: 0.0001, lr_step_epochs: 10, lr_gamma: 0.1, seed: 0, num_workers: 0}
postprocess: {score_threshold: 0.2, nms_iou: 0.15, max_boxes: 100}
