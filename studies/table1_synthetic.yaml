# Paper Table I on the synthetic data set: what each part of PyFu adds over the lidar backbone.
# Every row trains its fusion stage from the same lidar and camera stages of its seed (reused from
# the study's stage store). The data is the demo's set: run `pyfu demo` first (it generates
# outputs/demo/data), or run the study from the folder that holds outputs/demo/data.
name: table1_synthetic
description: "Table I: lidar only, late fusion, PFB with 1xIRB / 2xIRB / BRB+BB, PFB+PFH (BRB+BB)."
base: ../recipes/demo_cpu.yaml
seeds: [0, 1, 2]
set: {data.root: outputs/demo/data, data.train_sequences: ["00", "01", "02"]}
variants:
  lidar only: {recipe: ../recipes/demo_lidar_only.yaml}
  LF: {recipe: ../recipes/demo_late_fusion.yaml}
  PFB 1xIRB:
    recipe: ../recipes/demo_pfb.yaml
    set:
      "model.fusion.levels[0].block": {name: irb, params: {repeats: 1}}
      "model.fusion.levels[1].block": {name: irb, params: {repeats: 1}}
      "model.fusion.levels[2].block": {name: irb, params: {repeats: 1}}
  PFB 2xIRB:
    recipe: ../recipes/demo_pfb.yaml
    set:
      "model.fusion.levels[0].block": {name: irb, params: {repeats: 2}}
      "model.fusion.levels[1].block": {name: irb, params: {repeats: 2}}
      "model.fusion.levels[2].block": {name: irb, params: {repeats: 2}}
  PFB BRB+BB: {recipe: ../recipes/demo_pfb.yaml}
  PFB+PFH BRB+BB: {}   # the base: demo_cpu.yaml
