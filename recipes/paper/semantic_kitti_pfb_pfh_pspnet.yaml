# Paper §IV-B / Table IV "PyFu (Ours)" (61.9 mIoU): PFB + PFH (BRB+BB) with PSPNet (dilated
# ResNet-101) as camera backbone; KITTI images are small enough for full resolution (no extra
# downsampling). Camera stage lr 0.0001 (PSPNet). Its camera backbone differs from the other
# rows', so it trains its own camera stage, from the shared lidar-only checkpoint (run
# semantic_kitti_lidar_only.yaml first); the fusion stage then starts from that camera stage.
extends: [semantic_kitti_base.yaml]
name: semantic_kitti_pfb_pfh_pspnet
description: SemanticKITTI, PFB + PFH (BRB+BB), PSPNet camera backbone
model:
  camera_backbone:
    name: pspnet
    params: {depth: 101, extra_downsample: false}
    num_classes: 20
train:
  out_dir: runs/paper/semantic_kitti_pfb_pfh_pspnet
  stages:
    - name: camera
      init_from: runs/paper/semantic_kitti_lidar_only/lidar
      batch_size: 4   # per process, assuming 1 GPU (= the paper's global 4); under torchrun --nproc_per_node=N give 4/N
      epochs: 200
      optimizer: {name: sgd, lr: 0.0001, momentum: 0.9, weight_decay: 0.0001}
      flip: 0.5
      crop: [300, 600]
      blur: 0.5
      rotation_deg: 5.0
    - name: fusion
      batch_size: 16   # per process, assuming 1 GPU (= the paper's global 16); under torchrun --nproc_per_node=N give 16/N
      epochs: 50
      optimizer: {name: sgd, lr: 0.07, momentum: 0.9, weight_decay: 0.0001}
      flip: 0.5
