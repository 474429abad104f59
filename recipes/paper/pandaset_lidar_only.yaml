# Paper Table III "Lidar Backbone" (59.0 mIoU).
extends: [pandaset_base.yaml]
name: pandaset_lidar_only
description: PandaSet, lidar backbone (efficientps_rv) alone
model:
  camera_backbone: null
  fusion: null
  head: null
  late_fusion: null
train:
  out_dir: runs/paper/pandaset_lidar_only
  stages:
    - name: lidar
      batch_size: 16   # per process, assuming 1 GPU (= the paper's global 16); under torchrun --nproc_per_node=N give 16/N
      epochs: 150
      optimizer: {name: adam, lr: 0.001, weight_decay: 0.0001}
      flip: 0.5
      crop: [64, 1024]
