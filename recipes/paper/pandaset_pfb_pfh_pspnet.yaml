# Paper Table III "PFB + PFH, PSPNet, add. down." (64.4 mIoU).
extends: [pandaset_pfb_pspnet.yaml]
name: pandaset_pfb_pfh_pspnet
description: PandaSet, PFB + PFH (BRB+BB), PSPNet camera backbone on the 2x downsampled image
model:
  head:
    name: pyramid_fusion
    params: {channels: 96, dpc_levels: 1}   # late_fusion defaults to true (kept out: rows swap the head)
  late_fusion:
    block: {name: brb_bb}
train:
  out_dir: runs/paper/pandaset_pfb_pfh_pspnet
