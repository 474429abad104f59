# Paper Table I row 2 "LF" (57.9 mIoU): late fusion only, "fuses the final feature maps of both
# backbones with the presented fusion module": ONE fusion module, the lidar decoder's final
# features as primary, the camera's final features as secondary; no Pyramid Fusion Backbone, no
# head. The paper does not name the block of this baseline: BRB+BB, the strategy of the other
# Table I rows. Grid (1, 2): the finest PFB grid, one octave finer horizontally than the lidar
# decoder's (1, 4).
extends: [semantic_kitti_base.yaml]
name: semantic_kitti_late_fusion
description: SemanticKITTI, late fusion only (LF baseline)
model:
  fusion: null
  head: null
  late_fusion:
    block: {name: brb_bb}
    grid_stride: [1, 1]
train:
  out_dir: runs/paper/semantic_kitti_late_fusion
