# Paper Table II "PFB + PFH, 2x IRB" (60.2 mIoU): 2x IRB in every fusion module, late fusion included.
extends: [semantic_kitti_base.yaml]
name: semantic_kitti_pfb_pfh_irb2
description: SemanticKITTI, PFB + PFH with 2x IRB fusion
model:
  fusion:
    levels:
      - {grid_stride: [1, 1], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [1, 4], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [2, 8], block: {name: irb, params: {repeats: 2}}}
  late_fusion:
    block: {name: irb, params: {repeats: 2}}
train:
  out_dir: runs/paper/semantic_kitti_pfb_pfh_irb2
