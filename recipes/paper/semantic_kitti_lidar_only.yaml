# Paper Table I row 1 / Table II "Lidar Backbone" (56.7 mIoU): the lidar backbone alone.
extends: [semantic_kitti_base.yaml]
name: semantic_kitti_lidar_only
description: SemanticKITTI, lidar backbone (efficientps_rv) alone
model:
  camera_backbone: null
  fusion: null
  head: null
  late_fusion: null
train:
  out_dir: runs/paper/semantic_kitti_lidar_only
  stages:
    - name: lidar
      batch_size: 16   # per process, assuming 1 GPU (= the paper's global 16); under torchrun --nproc_per_node=N give 16/N
      epochs: 150
      optimizer: {name: sgd, lr: 0.07, momentum: 0.9, weight_decay: 0.0001}
      flip: 0.5
      crop: [64, 1024]
