# Paper Table III "PFB, EfficientPS" (63.1 mIoU): PFB with the lidar semantic head, no late fusion.
extends: [pandaset_base.yaml]
name: pandaset_pfb_efficientps
description: PandaSet, PFB (BRB+BB), EfficientPS camera backbone at full resolution
model:
  head:
    name: lidar_semantic
    params: {channels: 96, dpc_levels: 1}
  late_fusion: null
train:
  out_dir: runs/paper/pandaset_pfb_efficientps
