# The CPU demo: small backbones on the synthetic data set at reduced resolution.
# PyFu with PFB + PFH (late fusion) and the BRB+BB fusion strategy.
name: demo_cpu
description: Small PyFu (PFB + PFH, BRB+BB) on the synthetic street scenes, trained on CPU.
data:
  dataset: synthetic
  root: data/synthetic
  range_image: {height: 32, width: 512, fov_up_deg: 2.0, fov_down_deg: -24.8}
  camera_image: {height: 96, width: 320}
  overlap: {top: 0, left: 197, height: 20, width: 118}   # from `pyfu data overlap` on the synthetic set
  train_sequences: ["00"]
  valid_sequences: ["08"]
model:
  num_classes: 20
  lidar_backbone:
    name: small_rv
    params: {head_channels: 8}   # final = 3 x 8: late fusion runs at (1,1) of the crop, kept narrow for the CPU
  camera_backbone:
    name: small_camera
    params: {head_channels: 8}
  fusion:
    # Each lidar tap (strides (2,8), (4,16), (8,32)) fused at the next-finer tap's stride, the finest
    # at (1,1) of the crop, as the authors' code; block widths 0.75x the concatenation
    # (model.fusion_module.width); two-way FPN with laterals at 24 channels.
    neck: {channels: 24}
    levels:
      - {grid_stride: [1, 1], block: {name: brb_bb}}
      - {grid_stride: [2, 8], block: {name: brb_bb}}
      - {grid_stride: [4, 16], block: {name: brb_bb}}
  head:
    name: pyramid_fusion
    params: {channels: 8}   # 3 x 8 = 24 channels at (1,1); late_fusion defaults to true
  late_fusion:
    block: {name: brb_bb}
train:
  out_dir: runs/demo_cpu
  precision: fp32   # bf16 is ~20% faster on this kind of CPU but scored lower in the demo
  stages:
    - {name: lidar, batch_size: 8, iterations: 160, optimizer: {name: adam, lr: 0.002}, flip: 0.5}
    - {name: camera, batch_size: 8, iterations: 80, optimizer: {name: adam, lr: 0.002}, flip: 0.5}
    - {name: fusion, batch_size: 8, iterations: 120, optimizer: {name: adam, lr: 0.002}, flip: 0.5}
