# Ablation: late fusion only (LF): the decoders' features fused, no Pyramid Fusion Backbone.
extends: demo_cpu.yaml
name: demo_late_fusion
model:
  fusion: null
  head: null
  late_fusion:
    block: {name: brb_bb}     # at (1,1) of the crop: lidar final (upsampled) + camera final
train:
  out_dir: runs/demo_late_fusion
