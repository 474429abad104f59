"""The ``pyfu`` command: one module per command group, each adding its sub-parsers.

Bad input raises :class:`~pyfu_registry.errors.PyfuError`; it is printed as one message
and the command exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from ..errors import PyfuError
from ..threads import prefer_passive_openmp

#: Command-group modules under ``pyfu_registry.cli``; each defines ``register(subparsers)``.
COMMAND_MODULES = (
    "plugins_cmd",
    "recipe_cmd",
    "graph_cmd",
    "check_cmd",
    "eval_labels_cmd",
    "data_cmd",
    "train_cmd",
    "eval_cmd",
    "predict_cmd",
    "demo_cmd",
    "study_cmd",
    "export_cmd",
)

EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every command group registered."""
    parser = argparse.ArgumentParser(
        prog="pyfu",
        description="PyFu registry: plugins, recipes, validation, training and evaluation "
        "of Pyramid Fusion Networks for camera+lidar 3D semantic segmentation.",
    )
    parser.add_argument(
        "--disable-plugin", action="append", default=[], metavar="NAME",
        help="disable a plugin by name or dist:name (repeatable; also PYFU_DISABLE_PLUGINS)",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(f"{__package__}.{module_name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    prefer_passive_openmp()  # before anything imports torch: OpenMP reads it once, when it loads
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    if args.disable_plugin:
        current = [n for n in os.environ.get("PYFU_DISABLE_PLUGINS", "").split(",") if n]
        os.environ["PYFU_DISABLE_PLUGINS"] = ",".join(current + args.disable_plugin)
    try:
        return int(args.func(args) or 0)
    except PyfuError as error:
        print(f"pyfu: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # output piped into head & co.: not an error
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the interpreter's flush at exit
        return 0
    except KeyboardInterrupt:
        print("pyfu: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
