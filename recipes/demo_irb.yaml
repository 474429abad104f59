# Ablation: fusion strategy 2xIRB instead of BRB+BB.
extends: demo_cpu.yaml
name: demo_irb
model:
  fusion:
    levels:
      - {grid_stride: [2, 4], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [4, 8], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [8, 16], block: {name: irb, params: {repeats: 2}}}
  late_fusion:
    block: {name: irb, params: {repeats: 2}}
train:
  out_dir: runs/demo_irb
