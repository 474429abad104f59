# Paper Table III "PFB, PSPNet, add. down." (60.0 mIoU): PSPNet needs the 2x downsampled image
# (memory); PFB with the lidar semantic head; camera trained at 0.001 in the fusion stage.
extends: [pandaset_base.yaml]
name: pandaset_pfb_pspnet
description: PandaSet, PFB (BRB+BB), PSPNet camera backbone on the 2x downsampled image
model:
  camera_backbone:
    name: pspnet
    params: {depth: 101, extra_downsample: true}
    num_classes: 20
  head:
    name: lidar_semantic
    params: {channels: 96, dpc_levels: 1}
  late_fusion: null
train:
  out_dir: runs/paper/pandaset_pfb_pspnet
  stages:
    - name: fusion
      init_from: runs/paper/pandaset_lidar_only/lidar
      batch_size: 8   # per process, assuming 1 GPU (= the paper's global 8); under torchrun --nproc_per_node=N give 8/N
      epochs: 50
      optimizer: {name: adam, lr: 0.001, weight_decay: 0.0001}
      flip: 0.5
      train_camera: true
      camera_lr: 0.001
