"""Benchmark the paper's PyFu model at full size on the CPU: parameters, FLOPs and latency per
component (lidar backbone, camera backbone, PFB, PFH) and in total, fp32 and bf16 autocast, and
achieved FLOP/s as a fraction of a plain matmul's measured in the same run.

FLOPs are counted by ``torch.utils.flop_counter.FlopCounterMode`` on the meta device (no
weights, no compute): 2 x multiply-adds of convolutions and matrix products; element-wise ops,
pooling, interpolation and ``grid_sample`` are not counted. Latency: batch 1,
``torch.inference_mode``, median (or ``--stat min``) of ``--runs`` rounds after ``--warmup``; a
round runs every component in both precisions once. PFH = pyramid head +
late fusion + classifier (+ upsampling to the crop); PFB includes pooling the projection mapping.

    .venv/bin/python benchmarks/bench_paper_models.py [--recipe R] [--runs 3] [--warmup 1] [--no-bf16]
        [--channels-last] [--threads N] [--stat median|min] [--baseline-set KEY=VALUE ...]

``--baseline-set`` builds a second model from the same recipe with those overrides and times
both round robin in the same run, then prints the ratios (recipe / baseline); ``@FILE`` reads
one override per line. The graph used before the authors' code was followed (issue 18):
``--baseline-set @benchmarks/previous_form.sets``. The stage numbering used before issue 11:

    --baseline-set "model.lidar_backbone.params.taps=[3,4,6]" "model.camera_backbone.params.taps=[3,4,6]"
        "model.fusion.levels[0].grid_stride=[2,4]" "model.fusion.levels[1].grid_stride=[4,8]"
        "model.fusion.levels[2].grid_stride=[8,16]"

Latencies on a shared machine move with its load (printed at start and end): with two OpenMP
threads on a busy 2-core machine every barrier waits for a descheduled thread and latencies grow
up to 30x; ``--threads 1`` stays stable there. ``--channels-last`` is what makes bf16 pay off on CPU.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from pyfu_registry import build_model, load_recipe

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RECIPE = ROOT / "recipes" / "paper" / "semantic_kitti_pfb_pfh_brb_bb.yaml"


def expand_sets(values: list[str]) -> list[str]:
    """``@FILE`` entries replaced by the file's ``KEY=VALUE`` lines (comments and blank lines skipped)."""
    out: list[str] = []
    for value in values:
        if value.startswith("@"):
            lines = Path(value[1:]).read_text().splitlines()
            out += [line for line in lines if line.strip() and not line.lstrip().startswith("#")]
        else:
            out.append(value)
    return out


def params(module: nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def fusion_parts(model: nn.Module) -> dict[str, Callable]:
    """Callables per component; each takes the previous components' outputs (see ``run_components``)."""
    fn = model.fusion_network

    def lidar(inputs: dict) -> object:
        return model.lidar_backbone(inputs["range"])

    def camera(inputs: dict) -> object:
        return model.camera_backbone(inputs["camera"])

    def pfb(inputs: dict) -> object:
        mappings = fn.pool_mappings(inputs["mapping"])
        return fn.pyramid_backbone(inputs["lidar"], inputs["camera_out"], mappings), mappings

    def pfh(inputs: dict) -> torch.Tensor:
        levels, mappings = inputs["pfb"]
        return fn.pyramid_head(levels, inputs["lidar"], inputs["camera_out"], mappings)

    def total(inputs: dict) -> object:
        return model(inputs["range"], inputs["camera"], inputs["mapping"])

    return {"lidar backbone": lidar, "camera backbone": camera, "PFB": pfb, "PFH": pfh, "total": total}


def make_inputs(recipe, device: str | torch.device = "cpu") -> dict:
    """Random range image and camera image of the recipe's sizes; a mapping with every crop pixel valid."""
    data = recipe.data
    crop = data.overlap.crop()
    generator = torch.Generator().manual_seed(0)
    rng = torch.randn(1, 5, data.range_image.height, data.range_image.width, generator=generator)
    cam = torch.randn(1, 3, data.camera_image.height, data.camera_image.width, generator=generator)
    uv = torch.rand(1, 2, crop.height, crop.width, generator=generator) * 2 - 1
    mapping = torch.cat([uv, torch.ones(1, 1, crop.height, crop.width)], dim=1)
    return {k: v.to(device) for k, v in {"range": rng, "camera": cam, "mapping": mapping}.items()}


def chain(parts: dict[str, Callable], inputs: dict) -> dict:
    """Run the components once in order, collecting what later components read."""
    state = dict(inputs)
    state["lidar"] = parts["lidar backbone"](state)
    state["camera_out"] = parts["camera backbone"](state)
    state["pfb"] = parts["PFB"](state)
    return state


def count_flops(recipe) -> dict[str, int]:
    """FLOPs per component, counted on a meta-device copy of the model."""
    with torch.device("meta"):
        model = build_model(recipe).eval()
        inputs = make_inputs(recipe, "meta")
        parts = fusion_parts(model)
        state = chain(parts, inputs)
        flops = {}
        for name, fn in parts.items():
            with FlopCounterMode(display=False) as counter:
                fn(state)
            flops[name] = counter.get_total_flops()
    return flops


def seconds(fn: Callable[[], object], warmup: int, runs: int, autocast: bool) -> list[float]:
    """Wall-clock seconds of ``runs`` calls after ``warmup`` calls, under inference mode (+ bf16 autocast)."""
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else contextlib.nullcontext()
    with torch.inference_mode(), ctx:
        for _ in range(warmup):
            fn()
        times = []
        for _ in range(runs):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
    return times


def matmul_flops_per_second(dtype: torch.dtype, n: int, warmup: int = 2, runs: int = 5) -> float:
    """FLOP/s of an ``n x n`` by ``n x n`` matmul in ``dtype``, best of ``runs`` (the practical peak)."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    return 2 * n ** 3 / min(seconds(lambda: torch.mm(a, b), warmup, runs, autocast=False))


def prepare(recipe, channels_last: bool) -> tuple[dict[str, int], dict[str, int], dict[str, Callable], dict]:
    """Parameter counts, FLOPs, component callables and model inputs of one recipe's model."""
    flops = count_flops(recipe)
    torch.manual_seed(0)
    model = build_model(recipe).eval()
    fn = model.fusion_network
    counts = {"lidar backbone": params(model.lidar_backbone), "camera backbone": params(model.camera_backbone),
              "PFB": params(fn.pfb), "PFH": params(fn.head) + params(fn.late_fusion) + params(fn.classifier)}
    counts["total"] = params(model)
    inputs = make_inputs(recipe)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
        inputs = {k: v.contiguous(memory_format=torch.channels_last) for k, v in inputs.items()}
    return counts, flops, fusion_parts(model), inputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default=str(DEFAULT_RECIPE))
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--matmul-size", type=int, default=2048)
    parser.add_argument("--no-bf16", action="store_true", help="fp32 only")
    parser.add_argument("--channels-last", action="store_true", help="model and images in channels_last memory format")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's choice)")
    parser.add_argument("--stat", choices=("median", "min"), default="median", help="latency statistic over the runs")
    parser.add_argument("--baseline-set", nargs="+", default=None, metavar="KEY=VALUE",
                        help="also time the recipe with these overrides (a baseline), round robin in the same run, "
                             "and print the ratios")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    recipe = load_recipe(args.recipe)
    recipes = {"recipe": recipe}
    if args.baseline_set:
        args.baseline_set = expand_sets(args.baseline_set)
        recipes["baseline"] = load_recipe(args.recipe, args.baseline_set)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"recipe {recipe.name}: range {recipe.data.range_image.height}x{recipe.data.range_image.width}, "
          f"camera {recipe.data.camera_image.height}x{recipe.data.camera_image.width}, "
          f"crop {recipe.data.overlap.height}x{recipe.data.overlap.width}")
    if args.baseline_set:
        print(f"baseline: the same recipe with {' '.join(args.baseline_set)}")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{'channels_last' if args.channels_last else 'NCHW'}, load average {load:.2f} at start")

    t0 = time.perf_counter()
    prepared = {key: prepare(r, args.channels_last) for key, r in recipes.items()}
    dtypes = [("fp32", False)] + ([] if args.no_bf16 else [("bf16", True)])
    peaks = {"fp32": matmul_flops_per_second(torch.float32, args.matmul_size)}
    if not args.no_bf16:
        peaks["bf16"] = matmul_flops_per_second(torch.bfloat16, args.matmul_size)
    states = {}
    for key, (_, _, parts, inputs) in prepared.items():
        for label, autocast in dtypes:
            ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else contextlib.nullcontext()
            with torch.inference_mode(), ctx:
                states[key, label] = chain(parts, inputs)
    # Round robin (every model, component and precision once per round), so that load changes on
    # a shared machine spread over all entries instead of hitting one.
    names = list(prepared["recipe"][2])
    times = {(key, label): {name: [] for name in names} for key in prepared for label, _ in dtypes}
    for round_index in range(args.warmup + args.runs):
        for key, (_, _, parts, _) in prepared.items():
            for label, autocast in dtypes:
                for name, f in parts.items():
                    t = seconds(lambda f=f, st=states[key, label]: f(st), 0, 1, autocast)
                    if round_index >= args.warmup:
                        times[key, label][name] += t
    reduce = statistics.median if args.stat == "median" else min
    latency = {k: {name: reduce(ts) for name, ts in per.items()} for k, per in times.items()}

    for key, (counts, flops, _, _) in prepared.items():
        header = f"{key + ': component':<26} {'params (M)':>10} {'GFLOP':>8}"
        for label, _ in dtypes:
            header += f" {label + ' ms':>10} {label + ' GFLOP/s':>13} {'% ' + label + ' mm':>10}"
        print()
        print(header)
        print("-" * len(header))
        for name in names:
            row = f"{name:<26} {counts[name] / 1e6:>10.2f} {flops[name] / 1e9:>8.1f}"
            for label, _ in dtypes:
                lat = latency[key, label][name]
                rate = flops[name] / lat
                row += f" {lat * 1e3:>10.1f} {rate / 1e9:>13.1f} {100 * rate / peaks[label]:>9.1f}%"
            print(row)
    if "baseline" in prepared:
        header = f"{'recipe / baseline':<26} {'params':>10} {'GFLOP':>8}" + "".join(f" {label + ' ms':>10}" for label, _ in dtypes)
        print()
        print(header)
        print("-" * len(header))
        (c1, f1, _, _), (c0, f0, _, _) = prepared["recipe"], prepared["baseline"]
        for name in names:
            row = f"{name:<26} {c1[name] / max(c0[name], 1):>10.2f} {f1[name] / max(f0[name], 1):>8.2f}"
            row += "".join(f" {latency['recipe', label][name] / latency['baseline', label][name]:>10.2f}"
                           for label, _ in dtypes)
            print(row)
    print()
    for label, peak in peaks.items():
        print(f"plain {label} matmul {args.matmul_size}^3: {peak / 1e9:.1f} GFLOP/s")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"FLOPs: 2 x multiply-adds of conv/matmul (FlopCounterMode, meta device); latency: batch 1, "
          f"{args.stat} of {args.runs} rounds after {args.warmup} warm-up; load average {load:.2f} at end; "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
