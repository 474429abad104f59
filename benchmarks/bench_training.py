"""Training throughput of the demo recipe on this machine.

* samples/s per stage (lidar, camera, fusion) for ``recipes/demo_cpu.yaml`` (warm-up excluded);
* the fusion stage's time per step split into the frozen backbones (no_grad) and the trainable part;
* DDP on CPU (gloo through torchrun): 2 processes x 1 thread vs 1 process x 1 thread (scaling
  efficiency) and vs 1 process x 2 threads (what the cores give without DDP).

Usage: ``.venv/bin/python benchmarks/bench_training.py [--iterations 30] [--precision bf16] [--json]``.
It generates its own small synthetic data set (under ``--work``) when missing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def make_data(root: Path, scans: int) -> Path:
    from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, read_stats, write_dataset

    if read_stats(root) is None:
        write_dataset(root, SynthConfig(sequences=("00", "08"), scans=scans, seed=0,
                                        scanner=ScannerConfig(beams=32, columns=512), image_hw=(96, 320)), workers=2)
    return root


def overrides(root: Path, out: Path, iterations: int, precision: str, batch: int) -> list[str]:
    values = [f"data.root={root}", f"train.out_dir={out}", f"train.precision={precision}", "train.progress=false",
              "train.log_every=5", "data.valid_sequences=[]"]
    for i in range(3):
        values += [f"train.stages[{i}].iterations={iterations}", f"train.stages[{i}].batch_size={batch}",
                   f"train.stages[{i}].class_weights=none"]
    return values


def end_record(metrics: Path) -> dict:
    from pyfu_registry.train.metrics_log import read_metrics

    return read_metrics(metrics, "end")[-1]


def bench_stages(root: Path, work: Path, iterations: int, precision: str, batch: int) -> dict:
    from pyfu_registry.recipe import load_recipe
    from pyfu_registry.train.engine import train

    recipe = load_recipe(REPO / "recipes" / "demo_cpu.yaml", overrides(root, work / "stages", iterations, precision, batch))
    out = {}
    for result in train(recipe):
        out[result.name] = {"samples_per_s": round(result.samples_per_s, 2),
                            "frozen_s_per_step": round(result.frozen_s_per_step, 4),
                            "trainable_s_per_step": round(result.trainable_s_per_step, 4)}
    return out


def bench_ddp(root: Path, work: Path, iterations: int, precision: str, batch: int) -> dict:
    """Lidar stage under torchrun with 1 and 2 processes (gloo); threads per process as labelled."""
    recipe = work / "ddp.yaml"
    recipe.write_text((REPO / "recipes" / "demo_cpu.yaml").read_text())
    torchrun = Path(sys.executable).with_name("torchrun")
    results = {}
    for procs, threads in ((1, 1), (1, 2), (2, 1)):
        out = work / f"ddp_{procs}x{threads}"
        sets = [a for o in overrides(root, out, iterations, precision, batch) for a in ("--set", o)]
        sets += ["--set", f"train.threads={threads}"]
        env = dict(os.environ, OMP_NUM_THREADS=str(threads))
        command = [str(torchrun), "--standalone", f"--nproc_per_node={procs}", "-m", "pyfu_registry.cli", "train",
                   str(recipe), "--stages", "lidar", *sets]
        t0 = time.perf_counter()
        done = subprocess.run(command, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"torchrun failed:\n{done.stderr[-3000:]}")
        record = end_record(out / "lidar" / "metrics.jsonl")
        results[f"{procs}proc_x{threads}thread"] = {"samples_per_s": round(record["samples_per_s"], 2),
                                                    "wall_s": round(time.perf_counter() - t0, 1)}
    one = results["1proc_x1thread"]["samples_per_s"]
    two = results["2proc_x1thread"]["samples_per_s"]
    results["scaling_efficiency_2proc_vs_1proc_1thread"] = round(two / (2 * one), 3) if one else None
    results["speedup_2proc_vs_1proc_2threads"] = round(two / results["1proc_x2thread"]["samples_per_s"], 3)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--precision", default="bf16", choices=["fp32", "bf16"])
    parser.add_argument("--scans", type=int, default=24)
    parser.add_argument("--work", type=Path, help="work folder (default: a temporary one)")
    parser.add_argument("--skip-ddp", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="pyfu_bench_train_"))
    root = make_data(work / "data", args.scans)
    report = {"precision": args.precision, "batch_size": args.batch_size, "iterations": args.iterations,
              "cpus": os.cpu_count(), "stages": bench_stages(root, work, args.iterations, args.precision, args.batch_size)}
    if not args.skip_ddp:
        report["ddp_lidar_stage"] = bench_ddp(root, work, args.iterations, args.precision, args.batch_size)
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"demo recipe, batch {args.batch_size}, {args.precision}, {args.iterations} iterations per stage, "
          f"{os.cpu_count()} CPUs")
    for name, row in report["stages"].items():
        print(f"  {name:7} {row['samples_per_s']:7.2f} samples/s   frozen {1000 * row['frozen_s_per_step']:7.1f} ms/step"
              f"   trainable {1000 * row['trainable_s_per_step']:7.1f} ms/step")
    if "ddp_lidar_stage" in report:
        print("DDP (gloo, torchrun), lidar stage:")
        for key, value in report["ddp_lidar_stage"].items():
            print(f"  {key}: {value}")


if __name__ == "__main__":
    main()
