# Paper Table II "PFB, 2x IRB" (58.8 mIoU).
extends: [semantic_kitti_pfb_brb_bb.yaml]
name: semantic_kitti_pfb_irb2
description: SemanticKITTI, PFB with 2x IRB fusion, lidar semantic head
model:
  fusion:
    levels:
      - {grid_stride: [1, 1], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [1, 4], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [2, 8], block: {name: irb, params: {repeats: 2}}}
train:
  out_dir: runs/paper/semantic_kitti_pfb_irb2
