# Ablation: the lidar backbone alone (paper Table I, first row).
extends: demo_cpu.yaml
name: demo_lidar_only
model:
  camera_backbone: null
  fusion: null
  head: null
  late_fusion: null
train:
  out_dir: runs/demo_lidar_only
  stages:
    - {name: lidar, batch_size: 8, iterations: 160, optimizer: {name: adam, lr: 0.002}, flip: 0.5}
