"""GPU check: a short fusion-stage training on CUDA with fp16 AMP (autocast + GradScaler), and
the same stage as a 1-GPU NCCL DDP run through torchrun; prints samples/s.

Self-contained: generates a small synthetic data set, pretrains the backbones for a few
iterations, then times the fusion stage. Exits 0 with a clear message where no GPU exists.

Usage: ``python benchmarks/gpu_check.py [--iterations 60] [--batch-size 16] [--work DIR]``.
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--scans", type=int, default=32)
    parser.add_argument("--work", type=Path)
    args = parser.parse_args()

    import torch

    if not torch.cuda.is_available():
        print("gpu_check: no CUDA device available; skipping (nothing to check on this machine)")
        return 0
    from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, write_dataset
    from pyfu_registry.recipe import load_recipe
    from pyfu_registry.train.engine import train
    from pyfu_registry.train.metrics_log import read_metrics

    work = args.work or Path(tempfile.mkdtemp(prefix="pyfu_gpu_check_"))
    root = work / "data"
    t0 = time.perf_counter()
    write_dataset(root, SynthConfig(sequences=("00", "08"), scans=args.scans, seed=0,
                                    scanner=ScannerConfig(beams=32, columns=512), image_hw=(96, 320)), workers=2)
    print(f"gpu_check: {torch.cuda.get_device_name(0)}; data in {time.perf_counter() - t0:.0f} s -> {root}")
    out = work / "run"
    base = [f"data.root={root}", f"train.out_dir={out}", "train.device=cuda", "train.precision=fp16",
            "train.progress=false", "train.log_every=10", "data.num_workers=4"]
    stage_sets = []
    for i, its in enumerate((20, 20, args.iterations)):
        stage_sets += [f"train.stages[{i}].iterations={its}", f"train.stages[{i}].batch_size={args.batch_size}"]
    recipe_path = REPO / "recipes" / "demo_cpu.yaml"
    recipe = load_recipe(recipe_path, base + stage_sets)
    report: dict = {"device": torch.cuda.get_device_name(0), "batch_size": args.batch_size}
    t0 = time.perf_counter()
    for result in train(recipe):
        report[f"single_gpu_fp16/{result.name}"] = {
            "samples_per_s": round(result.samples_per_s, 1), "valid_miou": result.valid.get("miou"),
            "frozen_ms_per_step": round(1000 * result.frozen_s_per_step, 2),
            "trainable_ms_per_step": round(1000 * result.trainable_s_per_step, 2)}
    report["single_gpu_wall_s"] = round(time.perf_counter() - t0, 1)
    scaler_state = read_metrics(out / "fusion" / "metrics.jsonl", "end")
    report["fp16_fusion_finished"] = bool(scaler_state)

    # The fusion stage again, as a 1-process NCCL DDP run through torchrun, from the same backbones.
    ddp_out = work / "ddp"
    sets = base + [f"train.out_dir={ddp_out}"] + stage_sets + [f"train.stages[2].init_from={out / 'camera'}"]
    command = [str(Path(sys.executable).with_name("torchrun")), "--standalone", "--nproc_per_node=1", "-m",
               "pyfu_registry.cli", "train", str(recipe_path), "--stages", "fusion"]
    for s in sets:
        command += ["--set", s]
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=dict(os.environ))
    if done.returncode != 0:
        print(done.stdout[-2000:], done.stderr[-4000:], sep="\n")
        print("gpu_check: FAILED (torchrun NCCL run)")
        return 1
    end = read_metrics(ddp_out / "fusion" / "metrics.jsonl", "end")[-1]
    start = read_metrics(ddp_out / "fusion" / "metrics.jsonl", "start")[-1]
    checksum = read_metrics(ddp_out / "fusion" / "metrics.jsonl", "rank_checksum")[-1]
    report["ddp_nccl_1gpu/fusion"] = {"samples_per_s": round(end["samples_per_s"], 1), "world_size": start["world_size"],
                                      "device": start["device"], "identical": checksum["identical"],
                                      "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(report, indent=2))
    print("gpu_check: OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
