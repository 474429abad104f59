# Shared base of the paper's PandaSet recipes (Table III): data geometry, backbones and the
# paper's training hyper-parameters (§IV-A). The base itself is Table III "PFB + PFH,
# EfficientPS" (67.8 mIoU); each row's recipe extends it.
#
# PandaSet has no camera labels: there is no camera stage; the camera backbone starts from
# Cityscapes weights (set --set model.camera_backbone.checkpoint=PATH, nothing is downloaded)
# and is trained in the fusion stage at its own learning rate (0.0001 EfficientPS, 0.001
# PSPNet: the paper's values for PandaSet, which differ from the camera-stage ones).
# Not published, our choice: epochs, bf16 autocast, and the sequence split (below).
name: pandaset_base
description: PyFu on PandaSet (PFB + PFH, BRB+BB fusion, EfficientPS camera backbone, full resolution)
data:
  dataset: pandaset
  root: data/pandaset                  # NNN/{lidar,camera/front_camera,annotations/semseg}
  # Pandar64: 64 lasers, +14.87 ... -24.91 deg, unevenly spaced; 0.2 deg horizontal resolution at
  # 10 Hz -> 1800 columns. One range-view row per laser (beam_table: the dev kit's Pandar64 table;
  # the uniform RangeNet++ pitch puts the 64 lasers in 29 rows and loses 54 % of the points to
  # shared pixels on the synthetic set, one row per laser none: docs/pandaset.md). Yaw 0 is the
  # Pandar64's forward axis -y (the dev kit's calibration: docs/pandaset.md).
  range_image: {height: 64, width: 1800, fov_up_deg: 15.0, fov_down_deg: -25.0, beam_table: pandar64}
  camera_image: {height: 1080, width: 1920}   # front camera, original resolution
  # Overlap field of view (paper: 61 x 266 range-view pixels), computed by `pyfu data overlap`
  # from the poses and intrinsics (front camera as the dev kit's static calibration places it):
  #   pyfu data synth --layout pandaset --out data/pandaset_synth --sequences 001 --scans 3 --image-size 108x192
  #   pyfu data overlap --dataset data/pandaset_synth --sequences 001 --centred
  # prints {top: 1, left: 762, height: 61, width: 276}, taken here: rows 1..61 are the 61 lasers
  # the camera sees (the paper's 61 rows), the camera's 52.4 deg are 262 columns from column 776
  # (its axis is 1.6 deg right of yaw 0), widened to 276 to be centred on yaw 0 for the flip. The
  # paper's 61 x 266 is thus our 61 x 262 (+ 14 columns of centring). On real PandaSet run the
  # same command on the training sequences; it refuses data whose camera is not near yaw 0.
  overlap: {top: 1, left: 762, height: 61, width: 276}
  # Split: the paper follows duerr2021lidarbased, which does not publish its sequences. Ours: the
  # 76 sequences with semantic annotations, in id order; the last 11 (115-158) validate, the
  # other 65 train. (Frames are the 80 per sequence; Pandar64 points only.)
  train_sequences: [
    "001", "002", "003", "005", "011", "013", "015", "016", "017", "019", "021", "023", "024",
    "027", "028", "029", "030", "032", "033", "034", "035", "037", "038", "039", "040", "041",
    "042", "043", "044", "046", "052", "053", "054", "056", "057", "058", "064", "065", "066",
    "067", "069", "070", "071", "072", "073", "077", "078", "080", "084", "088", "089", "090",
    "094", "095", "097", "098", "101", "102", "103", "105", "106", "109", "110", "112", "113"]
  valid_sequences: [
    "115", "116", "117", "119", "120", "122", "123", "124", "139", "149", "158"]
  num_workers: 4
model:
  num_classes: 15                      # 14 grouped classes + ignore
  lidar_backbone:
    name: efficientps_rv
    # the authors' encoder: no squeeze-excitation, leaky ReLU (in-place ABN), BN eps 1e-3, no stochastic depth;
    # semantic head 64 per branch: final = 192 channels
    params: {fpn_channels: 128, head_channels: 64, squeeze_excitation: false, activation: leaky_relu, bn_eps: 0.001,
             stochastic_depth: 0.0}
  camera_backbone:
    name: efficientps
    num_classes: 20                    # Cityscapes classes of the pretrained camera backbone
  fusion:
    # Each tap fused at the next-finer tap's stride (the authors' code); widths 0.75x the concatenation.
    levels:
      - {grid_stride: [1, 1], block: {name: brb_bb}}
      - {grid_stride: [1, 4], block: {name: brb_bb}}
      - {grid_stride: [2, 8], block: {name: brb_bb}}
  head:
    name: pyramid_fusion
    params: {channels: 96, dpc_levels: 1}   # late_fusion defaults to true (kept out: rows swap the head)
  late_fusion:
    block: {name: brb_bb}
train:
  out_dir: runs/paper/pandaset
  precision: bf16
  sync_batchnorm: true
  # Every row of Table III starts from the same pretrained lidar backbone and trains only its
  # fusion stage (the camera backbone trains inside it: no camera labels on PandaSet). Run the
  # table in order: 1. pandaset_lidar_only.yaml -> runs/paper/pandaset_lidar_only/lidar;
  # 2. any fusion row, which starts from that checkpoint (init_from). The lidar stage's
  # hyper-parameters (batch 16, Adam lr 0.001, flip 0.5, random crop 64 x 1024) live there.
  stages:
    # Fusion: lidar backbone frozen, camera backbone trained at camera_lr; batch 8, Adam lr 0.001,
    # flip only, no crop.
    - name: fusion
      init_from: runs/paper/pandaset_lidar_only/lidar
      batch_size: 8   # per process, assuming 1 GPU (= the paper's global 8); under torchrun --nproc_per_node=N give 8/N
      epochs: 50
      optimizer: {name: adam, lr: 0.001, weight_decay: 0.0001}
      flip: 0.5
      train_camera: true
      camera_lr: 0.0001
