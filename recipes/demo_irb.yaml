# Ablation: fusion strategy 2xIRB instead of BRB+BB.
extends: demo_cpu.yaml
name: demo_irb
model:
  fusion:
    levels:
      - {grid_stride: [1, 1], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [2, 8], block: {name: irb, params: {repeats: 2}}}
      - {grid_stride: [4, 16], block: {name: irb, params: {repeats: 2}}}
  late_fusion:
    block: {name: irb, params: {repeats: 2}}
train:
  out_dir: runs/demo_irb
