"""Core benchmark: static validation time, build time, the forward time of the resolver-built
model versus the same modules wired by hand in plain PyTorch, and the run-time guard's cost.

    .venv/bin/python benchmarks/bench_core.py [--recipe recipes/demo_cpu.yaml] [--batch 4] [--repeats 20]
    .venv/bin/python benchmarks/bench_core.py --validate-only --recipe recipes/paper/semantic_kitti_pfb_pfh_brb_bb.yaml

The hand-wired forward calls the very same leaf modules (backbones, alignment IRBs, fusion
blocks, aggregation convs, head, classifier) with the data flow written out inline, so the
ratio measures what the resolver's wiring costs; both run without the guard
(``model.guard: off``). The guarded model (``model.guard: first``, the default) has the same
weights; after its first call the guard only compares input shapes with those it checked.
All outputs are checked to be identical. ``--validate-only`` times static validation alone
(for full-size paper recipes, whose forward is too slow for a CPU).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from pyfu_registry import build_model, load_recipe, validate_recipe
from pyfu_registry.geometry.resample import pool_mapping, resample_to_crop, resample_to_size, sample_camera_features
from pyfu_registry.graph.guard import ContractGuard
from pyfu_registry.graph.modules import PyFuModel
from timing import median_time  # benchmarks/timing.py, beside this script

REPO = Path(__file__).resolve().parent.parent


def hand_wired_forward(model: PyFuModel, range_image, camera_image, mapping):
    """The PFB + PFH data flow written out by hand over the model's own leaf modules."""
    net = model.fusion_network
    crop = model.crop
    lidar = model.lidar_backbone(range_image)
    camera = model.camera_backbone(camera_image)
    levels = net.pfb.fusion_modules
    fused = []
    for k, m in enumerate(levels):
        grid_mapping = pool_mapping(mapping, m.grid_stride)
        primary = resample_to_crop(lidar.pyramid[k], m.primary_stride, crop, m.grid_stride)
        secondary = m.align(sample_camera_features(camera.pyramid[k], grid_mapping))
        fused.append(m.block(torch.cat([primary, secondary], 1)))
    down, up = list(fused), list(fused)
    for k in range(len(up) - 2, -1, -1):
        up[k] = up[k] + resample_to_size(up[k + 1], up[k].shape[-2:])
    for k in range(1, len(down)):
        down[k] = down[k] + resample_to_size(down[k - 1], down[k].shape[-2:])
    pyramid = [conv(a + b) for conv, a, b in zip(net.pfb.outputs, up, down)]
    features = net.head(pyramid)
    lf_camera, lf_lidar = net.late_fusion
    grid_mapping = pool_mapping(mapping, lf_camera.grid_stride)
    features = lf_camera.block(torch.cat([features, lf_camera.align(sample_camera_features(camera.final, grid_mapping))], 1))
    lidar_final = resample_to_crop(lidar.final, lf_lidar.secondary_stride, crop, lf_lidar.grid_stride)
    features = lf_lidar.block(torch.cat([features, lf_lidar.align(lidar_final)], 1))
    return F.interpolate(net.classifier(features), size=crop.size, mode="bilinear", align_corners=False)


def guard_seconds_per_forward(model: PyFuModel, inputs: tuple, repeats: int) -> tuple[int, float]:
    """The guards' own time in one forward after the first: each guard called (its pre-hook, where
    it has one, then its hook) on the very arguments and result it saw (a direct measure, unlike
    the difference of two noisy forwards)."""
    calls: list[tuple[ContractGuard, torch.nn.Module, tuple, object]] = []
    hooks = []
    for module in model.modules():
        for guard in [h for h in module._forward_hooks.values() if isinstance(h, ContractGuard)]:
            hooks.append(module.register_forward_hook(
                lambda m, a, r, g=guard: calls.append((g, m, a, r)) if not any(c[0] is g for c in calls) else None))
    model(*inputs)
    for hook in hooks:
        hook.remove()

    def all_guards() -> None:
        for guard, module, args, result in calls:
            before = getattr(guard, "before", None)  # the input-version pre-hook (none before issue 20)
            if before is not None:
                before(module, args)
            guard(module, args, result)

    return len(calls), median_time(all_guards, repeats * 10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default=str(REPO / "recipes" / "demo_cpu.yaml"))
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--validate-only", action="store_true", help="time static validation only")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch intra-op threads (0: torch's default; 1 is steadier on a busy 2-core machine)")
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    recipe = load_recipe(args.recipe)
    if args.validate_only:
        validate_s = median_time(lambda: validate_recipe(recipe), args.repeats)
        print(f"recipe {recipe.name}: static validation {validate_s * 1e3:.2f} ms (median of {args.repeats})")
        return
    if recipe.model.fusion is None or not recipe.model.late_fusion and recipe.model.head.name != "pyramid_fusion":
        raise SystemExit("this benchmark wires PFB + PFH by hand: use a pfb_pfh recipe")
    validate_s = median_time(lambda: validate_recipe(recipe), args.repeats)
    build_s = median_time(lambda: build_model(recipe), max(3, args.repeats // 4))
    model = build_model(load_recipe(args.recipe, ["model.guard=off"])).eval()
    guarded = build_model(load_recipe(args.recipe, ["model.guard=first"])).eval()
    guarded.load_state_dict(model.state_dict())
    plan = validate_recipe(recipe)
    b = args.batch
    inputs = (torch.randn(b, 5, *plan.graph_input.range_hw), torch.randn(b, 3, *plan.graph_input.camera_hw),
              torch.cat([torch.rand(b, 2, *plan.crop.size) * 2 - 1, (torch.rand(b, 1, *plan.crop.size) > 0.3).float()], 1))
    with torch.inference_mode():
        start = time.perf_counter()
        first_guarded = guarded(*inputs).logits  # the call that checks every plugin module
        first_guarded_s = time.perf_counter() - start
        reference = model(*inputs).logits
        assert torch.equal(reference, hand_wired_forward(model, *inputs)), "outputs differ"
        assert torch.equal(reference, first_guarded), "guarded outputs differ"
        # alternate call by call, so drift in machine load affects all alike
        resolver, by_hand, with_guard = [], [], []
        for _ in range(2):
            model(*inputs), hand_wired_forward(model, *inputs), guarded(*inputs)  # warm-up
        for _ in range(args.repeats):
            for times, forward in ((resolver, lambda: model(*inputs)),
                                   (by_hand, lambda: hand_wired_forward(model, *inputs)),
                                   (with_guard, lambda: guarded(*inputs))):
                start = time.perf_counter()
                forward()
                times.append(time.perf_counter() - start)
        guard_count, guard_s = guard_seconds_per_forward(guarded, inputs, args.repeats)
    resolver_s, hand_s, guarded_s = statistics.median(resolver), statistics.median(by_hand), statistics.median(with_guard)
    print(f"recipe {recipe.name}, batch {b}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"{'measure':<42}{'time':>12}")
    print(f"{'static validation':<42}{validate_s * 1e3:>10.2f} ms")
    print(f"{'build (allocate + init weights)':<42}{build_s * 1e3:>10.2f} ms")
    print(f"{'forward, resolver-built model':<42}{resolver_s * 1e3:>10.2f} ms")
    print(f"{'forward, same modules by hand':<42}{hand_s * 1e3:>10.2f} ms")
    print(f"{'ratio resolver / hand (goal <= 1.02)':<42}{resolver_s / hand_s:>12.3f}")
    print(f"{'first forward, guarded (checks, warm-up)':<42}{first_guarded_s * 1e3:>10.2f} ms")
    print(f"{'forward, guarded (model.guard first)':<42}{guarded_s * 1e3:>10.2f} ms")
    print(f"{'ratio guarded / unguarded (goal <= 1.01)':<42}{guarded_s / resolver_s:>12.3f}")
    print(f"{f'guards own time per forward ({guard_count} guards)':<42}{guard_s * 1e6:>10.1f} us")
    print(f"{'guards own time / unguarded forward':<42}{guard_s / resolver_s * 100:>11.4f}%")


if __name__ == "__main__":
    main()
