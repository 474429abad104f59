# Paper Table I row 3 "PFB" / Table II "PFB, BRB + BB" (59.1 mIoU): Pyramid Fusion Backbone with
# the lidar backbone's semantic head as pyramid head, no late fusion.
extends: [semantic_kitti_base.yaml]
name: semantic_kitti_pfb_brb_bb
description: SemanticKITTI, PFB (BRB+BB) with the lidar semantic head
model:
  head:
    name: lidar_semantic
    params: {channels: 96, dpc_levels: 1}
  late_fusion: null
train:
  out_dir: runs/paper/semantic_kitti_pfb_brb_bb
