"""``pyfu demo``: synthetic data, lidar → camera → fusion training, evaluation and a mIoU table."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import PyfuError


def _iterations(text: str) -> dict[str, int]:
    """``200`` (every stage) or ``lidar=300,camera=150,fusion=200``."""
    try:
        if "=" not in text:
            value = int(text)
            return {"lidar": value, "camera": value, "fusion": value}
        out = {}
        for item in text.split(","):
            key, _, value = item.partition("=")
            if key.strip() not in ("lidar", "camera", "fusion"):
                raise ValueError(key)
            out[key.strip()] = int(value)
        return out
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"bad --iterations {text!r} ({error}); use N or lidar=N,camera=N,fusion=N")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo", help="end-to-end CPU demo: data, three training stages, lidar-only vs late fusion vs PyFu",
        description="Generates the synthetic data set (training streets 00, 01, 02; validation 08), trains lidar -> "
        "camera -> fusion (PyFu) and the late-fusion variant's fusion stage from the same backbones, evaluates, and "
        "prints a mIoU table with the fused - lidar-only gap, the per-class IoU of the classes only the camera "
        "separates, and training vs validation mIoU; writes titled pictures with a class legend, the recipes it trained "
        "(OUT/recipes/) and prints the eval / predict / export commands that work on its outputs. A few minutes on CPU.")
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"), help="output folder (default: outputs/demo)")
    parser.add_argument("--scans", type=int, default=45, help="scans per sequence, four sequences (default: 45)")
    parser.add_argument("--iterations", type=_iterations, metavar="N|stage=N,...",
                        help="training iterations (default: lidar=100,camera=50,fusion=70)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--variants", default="late_fusion,pyfu",
                        help="fusion variants to train and compare: late_fusion, pyfu, pfb (default: late_fusion,pyfu)")
    parser.add_argument("--precision", choices=["fp32", "bf16"], default="fp32",
                        help="fp32 (default) or bf16 autocast (about 20%% faster on AVX-512 CPUs, slightly less accurate)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--recipes", type=Path, help="recipes folder (default: the repository's)")
    parser.add_argument("--resume", action="store_true", help="continue / reuse finished stages in OUT")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    from ..demo import DemoConfig, format_table, run_demo

    if args.scans < 2 or args.batch_size < 1:
        raise PyfuError("--scans must be at least 2 and --batch-size positive")
    config = DemoConfig(out=args.out, scans=args.scans, batch_size=args.batch_size, precision=args.precision,
                        seed=args.seed, variants=tuple(v.strip() for v in args.variants.split(",") if v.strip()),
                        progress=not args.no_progress, recipes_dir=args.recipes, resume=args.resume)
    if args.iterations:
        config.iterations.update(args.iterations)
    summary = run_demo(config)
    if args.json:
        import json

        print(json.dumps({k: v for k, v in summary.items() if k != "reports"}, indent=2))
    else:
        print(format_table(summary))
        print(f"\npictures and curves under {args.out / 'pictures'}, predictions under {args.out / 'predictions'}, "
              f"the recipes the demo trained under {args.out / 'recipes'}")
        print("next, on the demo's outputs (from this folder):")
        for command in summary["next_commands"]:
            print(f"  {command}")
    return 0
