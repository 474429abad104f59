# Ablation: PFB with the lidar semantic head as pyramid head (no late fusion).
extends: demo_cpu.yaml
name: demo_pfb
model:
  head:
    name: lidar_semantic
    params: {channels: 8}
  late_fusion: null
train:
  out_dir: runs/demo_pfb
