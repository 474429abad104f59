"""Benchmark the ONNX export: onnxruntime vs torch eager latency, side by side in one run, for
the demo model (full and lidar-only) and the paper model's lidar backbone, on the CPU.

Each case is exported with ``pyfu_registry.export.export_onnx`` (random weights; the parity
check of the export is printed as ``max|diff|``), then both runtimes run the same batch-1
input: median of ``--runs`` calls after one warm-up, torch under ``inference_mode`` with
``--threads`` threads, onnxruntime's CPU provider with as many intra-op threads.

    .venv/bin/python benchmarks/bench_export.py --threads 1 [--runs 10] [--cases demo,demo_lidar,paper_lidar]

On a shared machine the figures move with its load (printed at start and end); compare the
two columns of one row, measured in the same run.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch

from pyfu_registry import load_recipe
from pyfu_registry.export import ExportGraph, example_inputs, export_onnx, graph_names, load_model

from timing import median_time

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "demo": (ROOT / "recipes" / "demo_cpu.yaml", True),
    "demo_lidar": (ROOT / "recipes" / "demo_cpu.yaml", False),
    "paper_lidar": (ROOT / "recipes" / "paper" / "semantic_kitti_pfb_pfh_brb_bb.yaml", False),
}


def bench_case(name: str, runs: int, threads: int, folder: Path) -> dict:
    """Export one case, then time torch eager and onnxruntime on the same input."""
    import onnxruntime

    recipe_path, use_camera = CASES[name]
    recipe = load_recipe(recipe_path)
    start = time.perf_counter()
    report = export_onnx(recipe, folder / f"{name}.onnx", use_camera=use_camera)
    export_s = time.perf_counter() - start
    plan, model, _ = load_model(recipe, None)
    input_names, _ = graph_names(model, use_camera)
    graph = ExportGraph(model, use_camera=len(input_names) > 1).eval()
    inputs = example_inputs(plan, input_names, batch=1, seed=3)
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    session = onnxruntime.InferenceSession(report.file, options, providers=["CPUExecutionProvider"])
    feeds = {k: v.numpy() for k, v in inputs.items()}

    def eager() -> object:
        with torch.inference_mode():
            return graph(*inputs.values())

    return {"case": name, "input": "x".join(map(str, report.inputs[0].shape[1:])), "export_s": export_s,
            "max_abs_diff": report.max_abs_diff, "opset": report.opset,
            "torch_ms": 1e3 * median_time(eager, runs), "ort_ms": 1e3 * median_time(lambda: session.run(None, feeds), runs)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1, help="torch threads and onnxruntime intra-op threads")
    parser.add_argument("--cases", default=",".join(CASES), help=f"comma-separated subset of {', '.join(CASES)}")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cases = [c for c in args.cases.split(",") if c]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        parser.error(f"unknown case(s) {unknown}; choose from {', '.join(CASES)}")
    print(f"load average at start: {os.getloadavg()[0]:.2f}; threads {args.threads}; torch {torch.__version__}")
    header = f"{'case':<12} {'input':<12} {'export s':>9} {'max|diff|':>10} {'torch ms':>9} {'ort ms':>9} {'torch/ort':>9}"
    print(header)
    print("-" * len(header), flush=True)
    with tempfile.TemporaryDirectory() as folder:
        for case in cases:  # one row per case as it finishes: exports take minutes on a busy machine
            r = bench_case(case, args.runs, args.threads, Path(folder))
            print(f"{r['case']:<12} {r['input']:<12} {r['export_s']:>9.1f} {r['max_abs_diff']:>10.2e} "
                  f"{r['torch_ms']:>9.2f} {r['ort_ms']:>9.2f} {r['torch_ms'] / r['ort_ms']:>9.2f}", flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
