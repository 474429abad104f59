# Paper Table I row 4 "PFB + PFH" / Table II "PFB + PFH, BRB + BB" (60.6 mIoU): the full model,
# exactly the base.
extends: [semantic_kitti_base.yaml]
name: semantic_kitti_pfb_pfh_brb_bb
description: SemanticKITTI, PFB + PFH (BRB+BB), EfficientPS camera backbone
train:
  out_dir: runs/paper/semantic_kitti_pfb_pfh_brb_bb
