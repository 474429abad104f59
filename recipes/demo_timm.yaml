# The CPU demo with both backbones taken from timm by name: a MobileNetV3 on the range image
# (timm_rv: its first two downsamplings horizontal-only, taps at (1,4), (2,8), (4,16)) and a
# ResNet-18 on the camera (timm_camera: taps at 4, 8, 16). Random initialisation; a local timm
# state dict can be given as `weights:` (nothing is downloaded).
extends: demo_cpu.yaml
name: demo_timm
description: PyFu (PFB + PFH, BRB+BB) on timm backbones (MobileNetV3 range view, ResNet-18 camera).
model:
  lidar_backbone:
    name: timm_rv
    params: {model: mobilenetv3_small_100, fpn_channels: 32, head_channels: 32}
  camera_backbone:
    name: timm_camera
    params: {model: resnet18, fpn_channels: 32, head_channels: 32}
  fusion:
    levels:   # each tap at the next-finer tap's stride (the authors' rule), the finest at (1,1)
      - {grid_stride: [1, 1], block: {name: brb_bb}}
      - {grid_stride: [1, 4], block: {name: brb_bb}}
      - {grid_stride: [2, 8], block: {name: brb_bb}}
train:
  out_dir: runs/demo_timm
