"""JSON Schema of recipes, with each plugin reference narrowed to the registered plugins of its
kind and their parameter models, so editors can complete and check recipe files."""

from __future__ import annotations

import copy
from typing import Any

from ..registry import Registry, get_registry
from .schema import Recipe

MERGE_RULE = ("extends / --set: mappings merge key by key; a list (model.fusion.levels, train.stages, ...) or any "
              "other value replaces the base's whole, it is never merged item by item; a plugin reference naming "
              "another plugin replaces the base's reference (and its params).")

# (definition, property) -> plugin kind of the reference found there
_REFERENCE_SITES = {
    ("ModelConfig", "lidar_backbone"): "lidar_backbone",
    ("ModelConfig", "camera_backbone"): "camera_backbone",
    ("ModelConfig", "head"): "head",
    ("LevelConfig", "block"): "fusion_block",
    ("LateFusionConfig", "block"): "fusion_block",
}


def _plugin_variants(kind: str, base: dict[str, Any], registry: Registry) -> dict[str, Any]:
    variants = []
    for info in registry.all(kind):
        variant = copy.deepcopy(base)
        variant["properties"]["name"] = {"enum": [info.name, info.qualified_name], "description": info.summary}
        params = info.plugin.Params.model_json_schema()
        variant["properties"]["params"] = params
        variants.append(variant)
    return {"oneOf": variants} if variants else base


def recipe_json_schema(registry: Registry | None = None) -> dict[str, Any]:
    """The recipe JSON Schema with plugin names and parameters from ``registry``."""
    registry = registry or get_registry()
    schema = Recipe.model_json_schema()
    defs = schema.setdefault("$defs", {})
    for (definition, prop), kind in _REFERENCE_SITES.items():
        site = defs[definition]["properties"][prop]
        ref_holder = next((s for s in site.get("anyOf", [site]) if "$ref" in s), None)
        if ref_holder is None:
            continue
        base_name = ref_holder["$ref"].rsplit("/", 1)[-1]
        kind_def = f"{kind}_ref"
        if kind_def not in defs:
            defs[kind_def] = _plugin_variants(kind, defs[base_name], registry)
        ref_holder["$ref"] = f"#/$defs/{kind_def}"
        site.pop("default", None) if "default" in site and site["default"] is not None else None
    schema["title"] = "PyFu registry recipe"
    schema["description"] = f"{schema.get('description', '')} {MERGE_RULE}".strip()
    schema["properties"]["extends"] = {
        "anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}}],
        "description": f"Base recipe file(s), relative to this file, merged in order before it. {MERGE_RULE}",
    }
    return schema
