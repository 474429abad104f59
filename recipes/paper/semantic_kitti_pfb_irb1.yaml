# Paper Table II "PFB, 1x IRB" (58.5 mIoU).
extends: [semantic_kitti_pfb_brb_bb.yaml]
name: semantic_kitti_pfb_irb1
description: SemanticKITTI, PFB with 1x IRB fusion, lidar semantic head
model:
  fusion:
    levels:
      - {grid_stride: [1, 1], block: {name: irb, params: {repeats: 1}}}
      - {grid_stride: [1, 4], block: {name: irb, params: {repeats: 1}}}
      - {grid_stride: [2, 8], block: {name: irb, params: {repeats: 1}}}
train:
  out_dir: runs/paper/semantic_kitti_pfb_irb1
