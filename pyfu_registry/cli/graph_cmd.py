"""``pyfu graph RECIPE``: the assembled graph's nodes and edges, computed without weights."""

from __future__ import annotations

import argparse

from ._common import add_recipe_arguments, format_table, print_json, recipe_from_args
from .phases import Phases


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("graph", help="every node and edge of a recipe's graph with shapes and parameters",
                                   description="Channels, stride and spatial size of every output for the recipe's "
                                               "input size, and parameter counts (meta device: no weights).")
    add_recipe_arguments(parser)
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--quiet", action="store_true", help="no progress lines (shown when stderr is a terminal)")
    parser.set_defaults(func=_graph)


def _graph(args: argparse.Namespace) -> int:
    from ..graph import validate_recipe  # here, not at start-up of every command
    from ..graph.summary import graph_summary

    recipe = recipe_from_args(args)
    phases = Phases("pyfu graph", 2, enabled=False if args.quiet else None)
    phases.start("validate the graph (every plugin's specs, no weights)")
    plan = validate_recipe(recipe)
    phases.start("build it on the meta device (sizes, parameter counts)")
    summary = graph_summary(plan)
    phases.done()
    if args.json:
        print_json(summary)
        return 0
    inp = summary["input"]
    print(f"recipe {summary['recipe']} ({summary['variant']}): range {inp['range_image']}, camera "
          f"{inp['camera_image']}, overlap {inp['overlap']}")
    rows = []
    for node in summary["nodes"]:
        inputs = ", ".join(e["from"] for e in summary["edges"] if e["to"] == node["name"])
        for i, (port, out) in enumerate(node["outputs"].items()):
            rows.append((node["name"] if i == 0 else "", node["plugin"] or "-" if i == 0 else "", port,
                         out["channels"], "x".join(map(str, out["stride"])), "x".join(map(str, out["size"])),
                         f"{node['parameters']:,}" if i == 0 else "", inputs if i == 0 else ""))
    print(format_table(("node", "plugin", "output", "ch", "stride", "size", "params", "inputs"), rows))
    print(f"total parameters: {summary['parameters']:,}")
    return 0
