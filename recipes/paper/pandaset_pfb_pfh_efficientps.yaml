# Paper Table III "PFB + PFH, EfficientPS" (67.8 mIoU): exactly the base.
extends: [pandaset_base.yaml]
name: pandaset_pfb_pfh_efficientps
description: PandaSet, PFB + PFH (BRB+BB), EfficientPS camera backbone at full resolution
train:
  out_dir: runs/paper/pandaset_pfb_pfh_efficientps
