"""Recipes: the schema, loading with ``extends`` and ``--set`` overrides, and errors with paths."""

from .loader import dump_recipe, load_recipe, load_recipe_data
from .schema import Recipe

__all__ = ["Recipe", "dump_recipe", "load_recipe", "load_recipe_data"]
