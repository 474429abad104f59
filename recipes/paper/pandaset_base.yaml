# Shared base of the paper's PandaSet recipes (Table III): data geometry, backbones and the
# paper's training hyper-parameters (§IV-A). The base itself is Table III "PFB + PFH,
# EfficientPS" (67.8 mIoU); each row's recipe extends it.
#
# PandaSet has no camera labels: there is no camera stage; the camera backbone starts from
# Cityscapes weights (set --set model.camera_backbone.checkpoint=PATH, nothing is downloaded)
# and is trained in the fusion stage at its own learning rate (0.0001 EfficientPS, 0.001
# PSPNet: the paper's values for PandaSet, which differ from the camera-stage ones).
# Not published, our choice: epochs, bf16 autocast, and the sequence split (the paper follows
# duerr2021lidarbased, not reproduced here: fill in data.train_sequences / valid_sequences).
name: pandaset_base
description: PyFu on PandaSet (PFB + PFH, BRB+BB fusion, EfficientPS camera backbone, full resolution)
data:
  dataset: pandaset
  root: data/pandaset                  # NNN/{lidar,camera/front_camera,annotations/semseg}
  # Pandar64: 64 channels, +15 / -25 deg; 0.2 deg horizontal resolution at 10 Hz -> 1800 columns.
  range_image: {height: 64, width: 1800, fov_up_deg: 15.0, fov_down_deg: -25.0}
  camera_image: {height: 1080, width: 1920}   # front camera, original resolution
  # Overlap field of view (paper: 61 x 266 range-view pixels).
  # Columns: front camera centred on the sensor's forward axis (yaw 0 -> column 900, assuming the
  #   loader's sensor frame has x forward): (1800 - 266) // 2 = 767. (fx ~ 1970 px over 1920 px ->
  #   horizontal FoV ~ 52 deg ~ 260 columns; 266 keeps a margin.)
  # Rows: the camera's upper edge (~ +13.8 deg) lies just below the lidar's +15 deg, one to two
  #   rows into the image (v = (15 - pitch) / 40 * 64): top = 1; the paper's 61 rows then end
  #   at row 61 and leave out the bottom rows, which look at the ground below the camera's view.
  overlap: {top: 1, left: 767, height: 61, width: 266}
  train_sequences: []                  # the paper's split (duerr2021lidarbased): set it here
  valid_sequences: []
  num_workers: 4
model:
  num_classes: 15                      # 14 grouped classes + ignore
  lidar_backbone:
    name: efficientps_rv
    params: {fpn_channels: 128, head_channels: 128}
  camera_backbone:
    name: efficientps
    num_classes: 20                    # Cityscapes classes of the pretrained camera backbone
  fusion:
    channels: 128
    levels:
      - {grid_stride: [1, 2], block: {name: brb_bb}}
      - {grid_stride: [2, 4], block: {name: brb_bb}}
      - {grid_stride: [4, 8], block: {name: brb_bb}}
  head:
    name: pyramid_fusion
    params: {channels: 128, dpc_levels: 1}   # late_fusion defaults to true (kept out: rows swap the head)
  late_fusion:
    block: {name: brb_bb}
train:
  out_dir: runs/paper/pandaset
  precision: bf16
  sync_batchnorm: true
  stages:
    # Lidar backbone: batch 16, Adam lr 0.001, flip 0.5, random crop 64 x 1024.
    - name: lidar
      batch_size: 16
      epochs: 150
      optimizer: {name: adam, lr: 0.001, weight_decay: 0.0001}
      flip: 0.5
      crop: [64, 1024]
    # Fusion: lidar backbone frozen, camera backbone trained at camera_lr; batch 8, Adam lr 0.001,
    # flip only, no crop.
    - name: fusion
      batch_size: 8
      epochs: 50
      optimizer: {name: adam, lr: 0.001, weight_decay: 0.0001}
      flip: 0.5
      train_camera: true
      camera_lr: 0.0001
