"""``pyfu recipe validate | show | schema``: check recipes statically and print them resolved."""

from __future__ import annotations

import argparse
import sys

from ._common import add_recipe_arguments, print_json, recipe_from_args

# The graph, the loader and the schema are imported by the commands that use them, so that
# `pyfu` starts without them (start-up time of every command).


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("recipe", help="validate, show and describe recipes",
                                   description="Recipes are YAML data naming registered plugins.")
    commands = parser.add_subparsers(dest="recipe_command", metavar="COMMAND", required=True)
    validate = commands.add_parser("validate", help="check the whole graph statically (no weights allocated)")
    add_recipe_arguments(validate)
    validate.add_argument("--json", action="store_true", help="machine-readable output")
    validate.set_defaults(func=_validate)
    show = commands.add_parser("show", help="print the fully resolved recipe (extends and overrides applied)",
                               description="Print the recipe with its extends bases merged (mappings merge key by "
                               "key; lists and other values replace the base's) and the --set overrides applied.")
    add_recipe_arguments(show)
    show.add_argument("--allow-invalid", action="store_true",
                      help="print the merged recipe even when it is invalid, then its problems (exit 2)")
    show.set_defaults(func=_show)
    schema = commands.add_parser("schema", help="JSON Schema of recipes, from the registered plugins")
    schema.set_defaults(func=_schema)


def _validate(args: argparse.Namespace) -> int:
    from ..graph import validate_recipe
    from ..graph.summary import graph_nodes

    recipe = recipe_from_args(args)
    plan = validate_recipe(recipe)
    nodes = len(graph_nodes(plan))
    if args.json:
        print_json({"recipe": recipe.name, "valid": True, "variant": plan.variant, "nodes": nodes})
    else:
        print(f"ok: recipe {recipe.name!r} is valid ({plan.variant}, {nodes} graph nodes)")
    return 0


def _show(args: argparse.Namespace) -> int:
    import yaml

    from ..errors import RecipeError
    from ..graph import validate_recipe
    from ..recipe import dump_recipe, load_recipe_data

    merged = load_recipe_data(args.recipe, args.overrides) if args.allow_invalid else None
    try:
        recipe = recipe_from_args(args)
        validate_recipe(recipe)
    except RecipeError as error:
        if merged is None:
            raise
        print(yaml.safe_dump(merged, sort_keys=False), end="")  # what the merge produced, before any default
        print(f"pyfu: error: {error}", file=sys.stderr)
        return 2
    print(dump_recipe(recipe), end="")
    return 0


def _schema(args: argparse.Namespace) -> int:
    from ..recipe.json_schema import recipe_json_schema

    print_json(recipe_json_schema())
    return 0
