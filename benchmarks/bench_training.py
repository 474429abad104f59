"""Training throughput of the demo recipe on this machine.

* samples/s per stage (lidar, camera, fusion) for ``recipes/demo_cpu.yaml`` (warm-up excluded);
* the fusion stage's time per step split into the frozen backbones (no_grad) and the trainable part;
* DDP on CPU (gloo through torchrun): 2 processes x 1 thread vs 1 process x 1 thread (scaling
  efficiency) and vs 1 process x 2 threads (what the cores give without DDP);
* busy machine: a lidar-stage step with and without CPU-bound neighbour processes, under the old
  thread defaults (torch's thread count, OpenMP's default spinning wait) and the new ones
  (:mod:`pyfu_registry.threads`: the CPUs this process may use, ``OMP_WAIT_POLICY=PASSIVE``),
  each in a fresh process, side by side in one run (``--busy-only`` runs just this row).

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


BUSY_LOOP = "while True:\n    pass\n"


def busy_child(policy: str, root: Path, out: Path, iterations: int, precision: str, batch: int) -> None:
    """One lidar stage in this (fresh) process under the ``before`` or ``after`` thread defaults;
    prints ``{"s_per_step", "threads", "wait_policy"}`` as JSON."""
    import torch

    from pyfu_registry.recipe import load_recipe
    from pyfu_registry.train.engine import train

    values = [*overrides(root, out, iterations, precision, batch), "train.log_every=1"]  # the first step is warm-up
    if policy == "before":  # the old engine left torch's own thread count alone
        values.append(f"train.threads={torch.get_num_threads()}")
    recipe = load_recipe(REPO / "recipes" / "demo_cpu.yaml", values)
    result = train(recipe, stages=["lidar"])[0]
    from pyfu_registry.train.metrics_log import read_metrics

    losses = [record["loss"] for record in read_metrics(out / "lidar" / "metrics.jsonl", "train")]
    print(json.dumps({"s_per_step": batch / result.samples_per_s, "threads": torch.get_num_threads(),
                      "wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"), "losses": losses}))


def bench_busy(root: Path, work: Path, iterations: int, precision: str, batch: int, neighbours: int,
               repeats: int) -> dict:
    """Seconds per lidar step, idle and beside ``neighbours`` CPU-bound processes, old vs new
    defaults; the four cases alternate ``repeats`` times and each keeps its fastest run."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    load_before = os.getloadavg()[0]  # what else runs here: "idle" means no neighbour of ours
    best: dict[str, float] = {}
    threads: dict[str, int] = {}
    losses: set[tuple[float, ...]] = set()
    for repeat in range(repeats):
        for load in ("idle", "busy"):
            spinners = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(neighbours if load == "busy" else 0)]
            try:
                for policy in ("before", "after"):
                    out = work / f"busy_{policy}_{load}_{repeat}"
                    command = [sys.executable, __file__, "--busy-child", policy, "--work", str(work), "--out", str(out),
                               "--iterations", str(iterations), "--precision", precision, "--batch-size", str(batch)]
                    done = subprocess.run(command, env=env, capture_output=True, text=True)
                    if done.returncode != 0:
                        raise SystemExit(f"busy-machine child failed:\n{done.stderr[-3000:]}")
                    record = json.loads(done.stdout.strip().splitlines()[-1])
                    key = f"{policy}_{load}"
                    best[key] = min(best.get(key, float("inf")), record["s_per_step"])
                    threads[policy] = record["threads"]
                    losses.add(tuple(record["losses"]))
            finally:
                for spinner in spinners:
                    spinner.kill()
                    spinner.wait()
    report = {key: round(value, 3) for key, value in best.items()}
    report.update(neighbours=neighbours, repeats=repeats, load_average_1min=[round(load_before, 2), round(os.getloadavg()[0], 2)], threads_before=threads["before"], threads_after=threads["after"],
                  busy_over_idle_before=round(best["before_busy"] / best["before_idle"], 2),
                  busy_over_idle_after=round(best["after_busy"] / best["after_idle"], 2),
                  idle_after_over_before=round(best["after_idle"] / best["before_idle"], 3),
                  identical_losses=len(losses) == 1)
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--precision", default="bf16", choices=["fp32", "bf16"])
    parser.add_argument("--scans", type=int, default=24)
    parser.add_argument("--work", type=Path, help="work folder (default: a temporary one)")
    parser.add_argument("--skip-ddp", action="store_true")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--neighbours", type=int, default=1, help="CPU-bound processes of the busy-machine row")
    parser.add_argument("--busy-iterations", type=int, default=8, help="lidar steps per busy-machine case")
    parser.add_argument("--busy-repeats", type=int, default=2, help="rounds of the four busy-machine cases")
    parser.add_argument("--skip-busy", action="store_true")
    parser.add_argument("--busy-only", action="store_true", help="only the busy-machine row")
    parser.add_argument("--busy-child", choices=["before", "after"], help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.busy_child == "after":  # what the pyfu command does first, before anything imports torch
        from pyfu_registry.threads import prefer_passive_openmp

        prefer_passive_openmp()
    work = args.work or Path(tempfile.mkdtemp(prefix="pyfu_bench_train_"))
    root = make_data(work / "data", args.scans)
    if args.busy_child:
        busy_child(args.busy_child, root, args.out, args.iterations, args.precision, args.batch_size)
        return
    report = {"precision": args.precision, "batch_size": args.batch_size, "iterations": args.iterations,
              "cpus": os.cpu_count()}
    if not args.busy_only:
        report["stages"] = bench_stages(root, work, args.iterations, args.precision, args.batch_size)
        if not args.skip_ddp:
            report["ddp_lidar_stage"] = bench_ddp(root, work, args.iterations, args.precision, args.batch_size)
    if not args.skip_busy:
        report["busy_machine"] = bench_busy(root, work, args.busy_iterations, args.precision, args.batch_size,
                                            args.neighbours, args.busy_repeats)
    if args.json:
        print(json.dumps(report, indent=2))
        return
    iterations = f"{args.busy_iterations} lidar" if args.busy_only else f"{args.iterations}"
    print(f"demo recipe, batch {args.batch_size}, {args.precision}, {iterations} iterations per stage, "
          f"{os.cpu_count()} CPUs")
    for name, row in report.get("stages", {}).items():
        print(f"  {name:7} {row['samples_per_s']:7.2f} samples/s   frozen {1000 * row['frozen_s_per_step']:7.1f} ms/step"
              f"   trainable {1000 * row['trainable_s_per_step']:7.1f} ms/step")
    if "ddp_lidar_stage" in report:
        print("DDP (gloo, torchrun), lidar stage:")
        for key, value in report["ddp_lidar_stage"].items():
            print(f"  {key}: {value}")
    if "busy_machine" in report:
        busy = report["busy_machine"]
        print(f"busy machine: lidar step (s), idle vs beside {busy['neighbours']} CPU-bound process(es), "
              f"best of {busy['repeats']}, each case a fresh process; 1-min load average "
              f"{busy['load_average_1min'][0]:.1f} at the start, {busy['load_average_1min'][1]:.1f} at the end:")
        print(f"  {'defaults':30} {'idle':>7} {'busy':>7} {'busy/idle':>9}")
        for policy, label in (("before", f"before: {busy['threads_before']} threads, OpenMP spins"),
                              ("after", f"after: {busy['threads_after']} threads, PASSIVE")):
            print(f"  {label:30} {busy[policy + '_idle']:7.3f} {busy[policy + '_busy']:7.3f} "
                  f"{busy['busy_over_idle_' + policy]:8.2f}x")
        print(f"  idle, after / before: {busy['idle_after_over_before']:.3f}; the four cases' losses "
              f"{'are bit-identical' if busy['identical_losses'] else 'DIFFER'}")


if __name__ == "__main__":
    main()
