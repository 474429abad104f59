# Paper Table III "PFB + PFH, EfficientPS, add. down." (65.3 mIoU): the camera image halved
# before the camera backbone.
extends: [pandaset_base.yaml]
name: pandaset_pfb_pfh_efficientps_downsample
description: PandaSet, PFB + PFH (BRB+BB), EfficientPS camera backbone on the 2x downsampled image
model:
  camera_backbone:
    params: {extra_downsample: true}
train:
  out_dir: runs/paper/pandaset_pfb_pfh_efficientps_downsample
