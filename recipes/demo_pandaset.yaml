# The PandaSet path on CPU: small backbones on synthetic street scenes written in the PandaSet
# development kit's layout, trained as the paper trains on PandaSet (Table III): a lidar stage,
# then a fusion stage with the camera backbone trainable (PandaSet has no camera labels: no
# camera stage; the camera backbone starts from scratch here, or from a local weights file given
# as model.camera_backbone.checkpoint). 14 grouped classes + ignore.
#
#   pyfu data synth --layout pandaset --out data/pandaset_synth --sequences 001,002 --scans 40 \
#       --beams 32 --columns 720 --image-size 144x256
#   pyfu train recipes/demo_pandaset.yaml                  # stages in runs/demo_pandaset/
#   pyfu eval recipes/demo_pandaset.yaml --checkpoint runs/demo_pandaset/fusion
#
# Split: sequence 001 trains, 002 validates (the synthetic set's two sequences).
name: demo_pandaset
description: Small PyFu (PFB + PFH, BRB+BB) on synthetic scenes in the PandaSet layout, trained on CPU.
data:
  dataset: pandaset
  root: data/pandaset_synth
  # Pandar64 geometry at half the lasers (every second one: --beams 32) and 0.5 deg columns, one
  # range-view row per laser (beam_table), yaw 0 on the Pandar64's forward -y (docs/pandaset.md).
  range_image: {height: 32, width: 720, fov_up_deg: 15.0, fov_down_deg: -25.0, beam_table: pandar64}
  camera_image: {height: 144, width: 256}     # PandaSet's front camera at 1/7.5 of 1080 x 1920
  # From `pyfu data overlap --dataset data/pandaset_synth --sequences 001,002 --centred`.
  overlap: {top: 1, left: 305, height: 30, width: 110}
  train_sequences: ["001"]
  valid_sequences: ["002"]
model:
  num_classes: 15
  lidar_backbone:
    name: small_rv
    params: {head_channels: 8}   # narrow decoders, as demo_cpu.yaml: late fusion runs at (1,1) of the crop
  camera_backbone:
    name: small_camera
    params: {head_channels: 8}
  fusion:
    neck: {channels: 24}
    levels:
      - {grid_stride: [1, 1], block: {name: brb_bb}}
      - {grid_stride: [2, 8], block: {name: brb_bb}}
      - {grid_stride: [4, 16], block: {name: brb_bb}}
  head:
    name: pyramid_fusion
    params: {channels: 8}
  late_fusion:
    block: {name: brb_bb}
train:
  out_dir: runs/demo_pandaset
  precision: fp32
  stages:
    - {name: lidar, batch_size: 8, iterations: 400, optimizer: {name: adam, lr: 0.002}, flip: 0.5}
    # The camera backbone trains here at camera_lr (from scratch: the demo's lr, not the paper's
    # 0.0001 for Cityscapes-pretrained weights).
    - {name: fusion, batch_size: 8, iterations: 300, optimizer: {name: adam, lr: 0.002}, flip: 0.5,
       train_camera: true, camera_lr: 0.002}
