"""Helpers shared by the command groups: recipe arguments, JSON output, tables."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..recipe import Recipe


def add_recipe_arguments(parser: argparse.ArgumentParser) -> None:
    """The recipe path and repeatable ``--set key.path=value`` overrides."""
    parser.add_argument("recipe", help="recipe YAML file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a recipe value, parsed as YAML (repeatable): --set model.fusion.channels=64, "
                        "list items by index: --set 'train.stages[0].iterations=100', a whole list: "
                        "--set 'model.fusion.levels=[{grid_stride: [2, 4]}]'")


def add_guard_argument(parser: argparse.ArgumentParser) -> None:
    """``--guard MODE``: when the run-time guard checks plugin outputs (overrides ``model.guard``)."""
    parser.add_argument("--guard", choices=["first", "always", "off"],
                        help="check each plugin module's outputs against its declared spec on the first call and "
                        "when the input size changes (first, the default), on every call (always), or never (off); "
                        "overrides model.guard")


def add_checkpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """The options ``eval`` and ``predict`` share: checkpoint, split, batch size, camera."""
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint file or stage folder")
    parser.add_argument("--split", default="valid", choices=["train", "valid"])
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--no-camera", action="store_true", help="run as if the camera were missing (lidar fallback)")
    add_accept_recipe_change(parser)


def add_accept_recipe_change(parser: argparse.ArgumentParser) -> None:
    """The flag that uses a checkpoint with a recipe of another model or data geometry (eval, predict, export)."""
    parser.add_argument("--accept-recipe-change", action="store_true",
                        help="use the checkpoint although the recipe's model or data geometry (range image, camera "
                        "image, crop) differs from the one it was trained with: results may then be for a geometry "
                        "the model never saw, and wrong")


def recipe_from_args(args: argparse.Namespace) -> Recipe:
    """Load the recipe named on the command line with its overrides (and ``--guard``, where offered)."""
    from ..recipe import load_recipe  # here: commands without a recipe start without the loader

    guard = getattr(args, "guard", None)
    return load_recipe(args.recipe, [*args.overrides, *([f"model.guard={guard}"] if guard else [])])


def print_json(data: Any) -> None:
    """Machine-readable output on stdout."""
    json.dump(data, sys.stdout, indent=2, sort_keys=False, default=str)
    sys.stdout.write("\n")


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain left-aligned text table."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
