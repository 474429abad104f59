# The camera backbone of Tables I-II (EfficientPS, from Cityscapes weights: set
# --set model.camera_backbone.checkpoint=PATH; nothing is downloaded), pretrained once on the
# KITTI semantic segmentation benchmark (images 0-149). It starts from the lidar-only row's
# checkpoint, so its own checkpoint holds both pretrained backbones: every fusion row of the
# tables starts from it (init_from in semantic_kitti_base.yaml). Run it after
# semantic_kitti_lidar_only.yaml and before any fusion row.
extends: [semantic_kitti_base.yaml]
name: semantic_kitti_camera
description: SemanticKITTI tables, shared camera stage (EfficientPS) on top of the lidar-only backbone
train:
  out_dir: runs/paper/semantic_kitti_camera
  stages:
    # Camera backbone: batch 4, lr 0.0007 (EfficientPS), flip, Gaussian blur p 0.5, random crop
    # 300 x 600, rotation +-5 deg.
    - name: camera
      init_from: runs/paper/semantic_kitti_lidar_only/lidar
      batch_size: 4   # per process, assuming 1 GPU (= the paper's global 4); under torchrun --nproc_per_node=N give 4/N
      epochs: 200
      optimizer: {name: sgd, lr: 0.0007, momentum: 0.9, weight_decay: 0.0001}
      flip: 0.5
      crop: [300, 600]
      blur: 0.5
      rotation_deg: 5.0
