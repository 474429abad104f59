# Paper Table II on the synthetic data set: the fusion strategy inside PFB + PFH. The rows share
# the lidar and camera stages of their seed; data: the demo's set (run `pyfu demo` first).
name: table2_synthetic
description: "Table II: PFB + PFH with the fusion strategies 1xIRB, 2xIRB and BRB+BB."
base: ../recipes/demo_cpu.yaml
seeds: [0, 1, 2]
set: {data.root: outputs/demo/data, data.train_sequences: ["00", "01", "02"]}
variants:
  PFB+PFH 1xIRB:
    recipe: ../recipes/demo_irb.yaml
    set:
      "model.fusion.levels[0].block.params.repeats": 1
      "model.fusion.levels[1].block.params.repeats": 1
      "model.fusion.levels[2].block.params.repeats": 1
      "model.late_fusion.block.params.repeats": 1
  PFB+PFH 2xIRB: {recipe: ../recipes/demo_irb.yaml}
  PFB+PFH BRB+BB: {}
