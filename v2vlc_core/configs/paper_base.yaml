# Paper scale (OPV2V numbers, shared/notes/opv2v-format.md): for users with GPUs.
# Shared tensor: 256 x 50 x 176 at stride 4 of the 704 x 200 pillar grid.
name: paper_base
description: PointPillars at OPV2V scale, no fusion (family base)
data: {max_cav: 5, comm_range: 70.0, eval_range: [-140.0, -40.0, 140.0, 40.0]}
pillars:
  lidar_range: [-140.8, -40.0, -3.0, 140.8, 40.0, 1.0]
  voxel_size: [0.4, 0.4, 4.0]
  max_points_per_pillar: 32
  max_pillars_train: 32000
  max_pillars_test: 70000
backbone:
  vfe_filters: 64
  layer_nums: [3, 5, 8]
  layer_strides: [2, 2, 2]
  num_filters: [64, 128, 256]
  upsample_strides: [1, 2, 4]
  num_upsample_filters: [128, 128, 128]
  shrink_channels: 256
  shrink_stride: 2
fusion: {method: none, uncertainty: false}
lcrn: {enabled: false, kernel_size: 5, base_channels: 64, uncertainty: true}
head: {anchor_size: [3.9, 1.6, 1.56], anchor_yaws_deg: [0.0, 90.0], anchor_z: -1.0, pos_iou: 0.6, neg_iou: 0.45}
loss: {cls_weight: 1.0, reg_weight: 2.0, focal_alpha: 0.25, focal_gamma: 2.0, smooth_l1_beta: 0.1111111111, det_weight: 1.0, repair_weight: 0.1}
channel: {train_mode: lossy, value_range: auto}
train: {epochs: 30, batch_size: 2, lr: 0.001, weight_decay: 0.0001, lr_step_epochs: 10, lr_gamma: 0.1, seed: 0, num_workers: 4}
postprocess: {score_threshold: 0.2, nms_iou: 0.15, max_boxes: 100}
