"""``pyfu export RECIPE --out FILE.onnx``: the model as ONNX (dynamic batch), checked with onnxruntime."""

from __future__ import annotations

import argparse
import sys

from ..errors import PyfuError
from ._common import add_accept_recipe_change, add_recipe_arguments, format_table, print_json, recipe_from_args
from ._common import add_recipe_arguments, format_table, print_json, recipe_from_args
from .phases import Phases


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export", help="export the model to ONNX and check it against torch with onnxruntime",
        description="Write the whole PyFu model (inputs range_image, camera_image, mapping; outputs logits on "
        "the overlap crop, lidar_logits, camera_logits) or, with --no-camera, the lidar-only fallback "
        "(range_image -> lidar_logits) as ONNX with a dynamic batch dimension, through torch's "
        "torch.export-based exporter. The file is then run with onnxruntime against torch eager on a random "
        "input of another batch size; it is written (atomically) only when the largest absolute difference "
        "is within --tolerance. Without --checkpoint the weights are random (for shape and deployment "
        "checks). Needs the 'export' extra (onnx, onnxscript, onnxruntime).")
    add_recipe_arguments(parser)
    parser.add_argument("--checkpoint", metavar="CKPT",
                        help="checkpoint file or stage folder, loaded as pyfu eval loads it (default: random weights)")
    parser.add_argument("--out", required=True, metavar="FILE.onnx", help="ONNX file to write")
    parser.add_argument("--no-camera", action="store_true", help="export the lidar-only fallback")
    add_accept_recipe_change(parser)
    parser.add_argument("--batch", type=int, default=1, metavar="N", help="batch size of the traced example (default 1)")
    parser.add_argument("--opset", type=int, metavar="N", help="ONNX opset (default: the exporter's)")
    parser.add_argument("--tolerance", type=float, default=1e-4, metavar="T",
                        help="largest accepted |onnxruntime - torch| (default 1e-4)")
    parser.add_argument("--no-optimize", action="store_true", help="skip the exporter's graph optimisation (faster)")
    parser.add_argument("--json", action="store_true",
                        help='print {"file", "inputs", "outputs", "max_abs_diff", "opset"} as JSON')
    parser.add_argument("--quiet", action="store_true", help="no progress lines (shown when stderr is a terminal)")
    parser.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from ..export import EXPORT_PHASES, export_onnx

    if args.batch < 1 or args.tolerance < 0:
        raise PyfuError("--batch must be positive and --tolerance not negative")
    recipe = recipe_from_args(args)
    if args.checkpoint is None:
        print("pyfu export: no --checkpoint: exporting RANDOM weights (for shape and deployment checks only)",
              file=sys.stderr)
    phases = Phases("pyfu export", len(EXPORT_PHASES) - (args.checkpoint is None), enabled=False if args.quiet else None)
    report = export_onnx(recipe, args.out, checkpoint=args.checkpoint, use_camera=not args.no_camera,
                         batch=args.batch, opset=args.opset, optimize=not args.no_optimize, tolerance=args.tolerance,
                         accept_recipe_change=args.accept_recipe_change, progress=phases.start)
    phases.done()
    if args.json:
        print_json(report.to_payload())
        return 0
    print(f"wrote {report.file} (opset {report.opset}, weights: {report.weights})")
    rows = [("input", t.name, "x".join(map(str, t.shape)), t.dtype) for t in report.inputs]
    rows += [("output", t.name, "x".join(map(str, t.shape)), t.dtype) for t in report.outputs]
    print(format_table(["", "name", "shape", "dtype"], rows))
    print(f"onnxruntime vs torch at batch {report.check_batch}: max |diff| = {report.max_abs_diff:.3g}")
    return 0
