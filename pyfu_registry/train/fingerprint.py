"""Stage fingerprint: a stable hash of everything that determines a training stage's result.

One implementation, used by ``pyfu train`` (stored in every checkpoint, checked by ``--resume``,
printed by ``--json``), by the engine's stage store (reuse a finished stage) and by ``pyfu study``.

What goes in (as recipe path → value, dict leaves flattened to dotted paths):

* ``data.*`` — the whole data section (``num_workers`` included: worker seeding changes the
  augmentations' random draws), and ``data.digest``, the data set's content
  (:func:`~pyfu_registry.data.digest.data_digest`: ``stats.json`` and the files' sizes and times);
* the model parts the stage trains and those built before them (construction order decides
  their random initialisation) or handed over to it: ``lidar`` → ``model.num_classes``,
  ``model.checkpoint``, ``model.lidar_backbone``; ``camera`` → also ``model.camera_backbone``;
  ``fusion`` → the whole model section;
* ``train.stages[i].*`` — the stage's own config, except the keys in :data:`FREE_STAGE_KEYS`;
* ``train.seed``, ``train.precision``, ``train.sync_batchnorm``, ``device.type`` (``cpu`` /
  ``cuda``, not the index);
* ``upstream.<name>`` — the fingerprints of the stages it starts from (the previous stage, or
  ``init_from``'s checkpoint);
* ``plugins.<dist:name>`` — distribution version of every plugin the included model parts name.

What stays out, because it cannot change the result: output paths (``train.out_dir``,
``--out``), ``name``/``description``, logging (``train.log_every``, ``train.progress``),
``train.threads``, ``train.device``'s index, ``model.guard``, and per stage ``checkpoint_every``, ``val_every``,
``val_batches`` and ``init_from``'s path (its checkpoint's fingerprint is in ``upstream``).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ..data.digest import data_digest
from ..errors import PyfuError
from ..recipe.schema import Recipe

#: Bump when the rule of what goes in changes (old fingerprints then never match new ones).
VERSION = 2

#: Stage keys that may change between runs without changing the stage's result.
FREE_STAGE_KEYS = frozenset({"checkpoint_every", "val_every", "val_batches", "init_from"})

#: Model keys that never change a result (when the run-time guard checks outputs).
FREE_MODEL_KEYS = frozenset({"guard"})

#: Model keys each stage's result depends on (``None``: the whole model section but the free keys).
MODEL_KEYS: dict[str, tuple[str, ...] | None] = {
    "lidar": ("num_classes", "checkpoint", "lidar_backbone"),
    "camera": ("num_classes", "checkpoint", "lidar_backbone", "camera_backbone"),
    "fusion": None,
}

#: How an absent path shows in :meth:`StageFingerprint.diff`.
ABSENT = "<absent>"


class FingerprintError(PyfuError):
    """A stored fingerprint that is malformed, or a stage that is not in the recipe."""


@dataclass(frozen=True)
class StageFingerprint:
    """What determines one stage's result (``parts``: path → value) and its hash (``digest``)."""

    stage: str
    digest: str
    parts: dict[str, Any] = field(hash=False, compare=False)

    def to_payload(self) -> dict[str, Any]:
        """Plain data for a checkpoint or JSON (tensors-and-primitives safe)."""
        return {"version": VERSION, "stage": self.stage, "digest": self.digest, "parts": dict(self.parts)}

    @classmethod
    def from_payload(cls, payload: Mapping[str, Any]) -> StageFingerprint:
        """Read what :meth:`to_payload` wrote; refuses a payload whose parts do not hash to its digest."""
        try:
            stage, digest, parts = str(payload["stage"]), str(payload["digest"]), dict(payload["parts"])
        except (KeyError, TypeError, ValueError) as error:
            raise FingerprintError(f"malformed stage fingerprint: {error!r}") from error
        if _digest(parts) != digest:
            raise FingerprintError(f"stage fingerprint {digest} of stage {stage!r} does not match its parts")
        return cls(stage, digest, parts)

    def diff(self, other: StageFingerprint) -> list[tuple[str, Any, Any]]:
        """``(path, self's value, other's value)`` for every path whose value differs, sorted by path."""
        paths = sorted(set(self.parts) | set(other.parts))
        return [(p, self.parts.get(p, ABSENT), other.parts.get(p, ABSENT)) for p in paths
                if self.parts.get(p, ABSENT) != other.parts.get(p, ABSENT)]


def format_diff(changes: list[tuple[str, Any, Any]]) -> str:
    """One ``path: old → new`` line per change."""
    return "\n".join(f"  {path}: {json.dumps(old)} → {json.dumps(new)}" for path, old, new in changes)


def stage_fingerprint(recipe: Recipe, stage: int | str, upstream: Mapping[str, str] | None = None, *,
                      device_type: str | None = None) -> StageFingerprint:
    """The fingerprint of ``recipe``'s stage (index or name) that starts from ``upstream``
    (name → digest of the stages or checkpoints it loads). ``device_type`` defaults to what
    ``train.device`` resolves to here."""
    index = _stage_index(recipe, stage)
    config = recipe.train.stages[index]
    parts: dict[str, Any] = {"fingerprint.version": VERSION}
    parts.update(_flatten("data", recipe.data.model_dump(mode="json")))
    parts["data.digest"] = data_digest(recipe.data.root)
    model = recipe.model.model_dump(mode="json")
    keys = MODEL_KEYS[config.name]
    for key in (sorted(set(model) - FREE_MODEL_KEYS) if keys is None else keys):
        parts.update(_flatten(f"model.{key}", model.get(key)))
    stage_dump = {k: v for k, v in config.model_dump(mode="json").items() if k not in FREE_STAGE_KEYS}
    parts.update(_flatten(f"train.stages[{index}]", stage_dump))
    parts["train.seed"] = recipe.train.seed
    parts["train.precision"] = recipe.train.precision
    parts["train.sync_batchnorm"] = recipe.train.sync_batchnorm
    parts["device.type"] = device_type or _device_type(recipe.train.device)
    for name, digest in sorted((upstream or {}).items()):
        parts[f"upstream.{name}"] = str(digest)
    for name, version in sorted(_plugin_versions(model if keys is None else {k: model.get(k) for k in keys}).items()):
        parts[f"plugins.{name}"] = version
    parts = json.loads(json.dumps(parts))  # the JSON form is what is hashed and stored
    return StageFingerprint(config.name, _digest(parts), parts)


def _stage_index(recipe: Recipe, stage: int | str) -> int:
    names = [s.name for s in recipe.train.stages]
    if isinstance(stage, int) and 0 <= stage < len(names):
        return stage
    if isinstance(stage, str) and stage in names:
        return names.index(stage)
    raise FingerprintError(f"stage {stage!r} is not in the recipe's train.stages {names}")


def _digest(parts: Mapping[str, Any]) -> str:
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _flatten(path: str, value: Any) -> dict[str, Any]:
    """Dict leaves (and the dicts inside lists) as ``path.key`` / ``path[i]``; other values as they are."""
    if isinstance(value, dict):
        if not value:
            return {path: {}}
        out: dict[str, Any] = {}
        for key in sorted(value):
            out.update(_flatten(f"{path}.{key}", value[key]))
        return out
    if isinstance(value, list) and any(isinstance(item, (dict, list)) for item in value):
        out = {}
        for i, item in enumerate(value):
            out.update(_flatten(f"{path}[{i}]", item))
        return out or {path: []}
    return {path: value}


def _device_type(device: str) -> str:
    if device == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    return device.split(":")[0]


def _plugin_names(value: Any) -> set[str]:
    """Every ``name`` of a plugin reference (a mapping with ``name`` and ``params``) inside ``value``."""
    if isinstance(value, dict):
        found = {str(value["name"])} if "name" in value and "params" in value else set()
        for item in value.values():
            found |= _plugin_names(item)
        return found
    if isinstance(value, list):
        return set().union(*(_plugin_names(item) for item in value)) if value else set()
    return set()


def _plugin_versions(model: Mapping[str, Any]) -> dict[str, str]:
    """Qualified name → distribution version of the plugins ``model`` names (as far as they are installed)."""
    from ..registry import get_registry

    registry = get_registry()
    versions: dict[str, str] = {}
    for name in _plugin_names(dict(model)):
        for info in registry.find(name):
            versions[info.qualified_name] = info.version
    return versions


#: Data paths that fix the geometry a model was trained for (the input sizes, the camera crop).
GEOMETRY_KEYS = ("range_image", "camera_image", "overlap")


def model_geometry(recipe_data: Mapping[str, Any], stage: str) -> dict[str, Any]:
    """What of a recipe (its JSON dump) fixes a ``stage`` checkpoint's model and data geometry, as
    path → value: the model parts the stage's fingerprint covers (start-weight paths left out: the
    checkpoint replaces them) and ``data.range_image`` / ``camera_image`` / ``overlap``."""
    model = dict(recipe_data.get("model") or {})
    keys = MODEL_KEYS.get(stage)
    chosen = sorted(set(model) - FREE_MODEL_KEYS) if keys is None else list(keys)
    parts: dict[str, Any] = {}
    for key in chosen:
        parts.update(_flatten(f"model.{key}", model.get(key)))
    data = dict(recipe_data.get("data") or {})
    for key in GEOMETRY_KEYS:
        parts.update(_flatten(f"data.{key}", data.get(key)))
    parts = {p: v for p, v in parts.items() if p != "model.checkpoint" and not p.endswith(".checkpoint")}
    return json.loads(json.dumps(parts))


def geometry_changes(recorded: Mapping[str, Any], recipe: Recipe, stage: str) -> list[tuple[str, Any, Any]]:
    """``(path, checkpoint's value, recipe's value)`` where ``recipe`` differs from the ``recorded``
    recipe of a ``stage`` checkpoint on what fixes the model and the data geometry."""
    old = model_geometry(recorded, stage)
    new = model_geometry(recipe.model_dump(mode="json"), stage)
    return [(p, old.get(p, ABSENT), new.get(p, ABSENT)) for p in sorted(set(old) | set(new))
            if old.get(p, ABSENT) != new.get(p, ABSENT)]
