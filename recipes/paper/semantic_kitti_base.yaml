# Shared base of the paper's SemanticKITTI recipes (Tables I and II, PSPNet row): data geometry,
# backbones and the paper's training hyper-parameters (§IV-A). The base itself is the full
# PyFu model of Table I row 4 / Table II "PFB + PFH, BRB + BB" (60.6 mIoU); each row's recipe
# extends it and changes only what its row changes.
#
# Backbone weights: pretrained weights are never downloaded. Put local files in place and set
#   --set model.lidar_backbone.checkpoint=PATH  (a pyfu or torchvision EfficientNet-B1 state dict)
#   --set model.camera_backbone.checkpoint=PATH (Cityscapes-pretrained weights, paper §IV-A)
# Not published, our choice: epochs per stage (below), bf16 autocast (the paper trains with
# mixed precision on V100s: use --set train.precision=fp16 there).
name: semantic_kitti_base
description: PyFu on SemanticKITTI (PFB + PFH, BRB+BB fusion, EfficientPS camera backbone)
data:
  dataset: semantic_kitti
  root: data/semantic_kitti            # dataset/sequences/NN/{velodyne,labels,image_2,calib.txt}
  camera_root: data/kitti_semantics    # KITTI semantic segmentation benchmark (camera stage; images 0-149 train)
  range_image: {height: 64, width: 2048, fov_up_deg: 3.0, fov_down_deg: -25.0}   # HDL-64E
  camera_image: {height: 376, width: 1241}
  # Overlap field of view (paper: 45 x 485 range-view pixels).
  # Columns: the camera looks along the lidar's x axis, yaw 0, which the projection puts at
  #   column W/2 = 1024; a 485-wide window centred there starts at (2048 - 485) // 2 = 781.
  #   (P2: fx ~ 718 px over 1241 px -> horizontal FoV ~ 82 deg ~ 466 columns of 2048; the
  #   paper's 485 keeps a small margin.)
  # Rows: v = (1 - (pitch + 25) / 28) * 64. The image spans about +-14.4 deg vertically
  #   (cy ~ 185 px, fy ~ 718 px), so its top edge (+14.4 deg) lies above the lidar's +3 deg:
  #   the overlap starts at the range image's top row, top = 0. Its bottom edge (-14.4 deg)
  #   lands near row 40; 45 rows reach -16.7 deg, the paper's window with a margin below.
  overlap: {top: 0, left: 781, height: 45, width: 485}
  train_sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "09", "10"]
  valid_sequences: ["08"]
  num_workers: 4
model:
  num_classes: 20                      # 19 classes + ignore
  lidar_backbone:
    name: efficientps_rv               # B1, stages 3, 4, 6 tapped at (1,4), (2,8), (4,16); FPN 128
    # the authors' encoder: no squeeze-excitation, leaky ReLU (in-place ABN), BN eps 1e-3, no stochastic depth;
    # semantic head 64 per branch: final = 192 channels
    params: {fpn_channels: 128, head_channels: 64, squeeze_excitation: false, activation: leaky_relu, bn_eps: 0.001,
             stochastic_depth: 0.0}
  camera_backbone:
    name: efficientps                  # B5, FPN 256 on stages 3, 4, 6, 9, full semantic head; taps 3, 4, 6
    num_classes: 20                    # Cityscapes training classes + ignore (KITTI semantic benchmark)
  fusion:
    # Each tap fused at the next-finer tap's stride (the authors' code): (1,1), (1,4), (2,8);
    # block widths 0.75x the concatenation (model.fusion_module.width); two-way FPN at 192 (neck).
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
  out_dir: runs/paper/semantic_kitti
  precision: bf16
  sync_batchnorm: true
  # Every row of Tables I-II starts from the same pretrained backbones and trains only its
  # fusion stage (paper §IV-A). Run a table in order (DESIGN §7, docs/architecture.md):
  #   1. semantic_kitti_lidar_only.yaml  -> runs/paper/semantic_kitti_lidar_only/lidar
  #   2. semantic_kitti_camera.yaml      -> runs/paper/semantic_kitti_camera/camera (both backbones)
  #   3. any fusion row (this stage), which starts from step 2's checkpoint.
  # (The lidar and camera stages' hyper-parameters live in those two recipes.)
  stages:
    # Fusion: both backbones frozen (parameters and normalisation statistics), batch 16,
    # SGD lr 0.07, flip only, no crop (the overlap is small).
    - name: fusion
      init_from: runs/paper/semantic_kitti_camera/camera
      batch_size: 16   # per process, assuming 1 GPU (= the paper's global 16); under torchrun --nproc_per_node=N give 16/N
      epochs: 50
      optimizer: {name: sgd, lr: 0.07, momentum: 0.9, weight_decay: 0.0001}
      flip: 0.5
