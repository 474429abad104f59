# Three rows of Table I (lidar only, LF, PFB+PFH) at a quarter of the demo's iterations (lidar 100,
# camera 50, fusion 75): the study measured on a shared two-core machine (README). Data: the
# demo's set (run `pyfu demo` first); add `--seeds 0,1,2` for the spread.
name: table1_quick
base: ../recipes/demo_cpu.yaml
seeds: [0]
set: {data.root: outputs/demo/data, data.train_sequences: ["00", "01", "02"],
      "train.stages[0].iterations": 100}
variants:
  lidar only: {recipe: ../recipes/demo_lidar_only.yaml}
  LF:
    recipe: ../recipes/demo_late_fusion.yaml
    set: {"train.stages[1].iterations": 50, "train.stages[2].iterations": 75}
  PFB+PFH BRB+BB:
    set: {"train.stages[1].iterations": 50, "train.stages[2].iterations": 75}
