"""Label configurations: raw data-set label ids, the learning map to training ids and back.

Shipped configurations live in ``data/resources``: ``semantic-kitti`` (also used by the synthetic
data set), ``pandaset`` (42 classes grouped into 14) and ``cityscapes`` (KITTI semantic images).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from ..errors import DataError

#: Data set name -> shipped label configuration name.
DATASET_LABEL_CONFIG = {"synthetic": "semantic-kitti", "semantic_kitti": "semantic-kitti", "pandaset": "pandaset"}

_UNKNOWN = -1


@dataclass(frozen=True)
class LabelConfig:
    """A label configuration; ``lookup[raw] -> training id`` (-1 for ids the map does not know)."""

    name: str
    source: str
    labels: dict[int, str]
    lookup: np.ndarray = field(repr=False)
    learning_map_inv: np.ndarray = field(repr=False)
    class_names: tuple[str, ...]
    colours_rgb: np.ndarray = field(repr=False)
    ignore: tuple[bool, ...]

    @property
    def num_classes(self) -> int:
        """Training classes, the ignore class 0 included."""
        return len(self.class_names)

    @property
    def learning_map(self) -> dict[int, int]:
        """The learning map as a dict (raw id -> training id)."""
        return {int(k): int(v) for k, v in enumerate(self.lookup) if v != _UNKNOWN}

    def map_labels(self, raw: np.ndarray, *, source: str | Path | None = None, strict: bool = False) -> np.ndarray:
        """Raw label ids -> training ids (int64). Unknown ids become 0, or, with ``strict``,
        raise :class:`DataError` naming ``source`` (the file the labels came from)."""
        raw = np.asarray(raw).astype(np.int64, copy=False)
        inside = (raw >= 0) & (raw < len(self.lookup))
        mapped = np.full(raw.shape, _UNKNOWN, dtype=np.int64)
        mapped[inside] = self.lookup[raw[inside]]
        unknown = mapped == _UNKNOWN
        if unknown.any():
            if strict:
                bad = sorted(set(np.unique(raw[unknown]).tolist()))[:10]
                where = f"{source}: " if source is not None else ""
                raise DataError(f"{where}label id(s) {bad} are not in the {self.name} learning map ({self.source})")
            mapped[unknown] = 0
        return mapped

    def unmap(self, train_ids: np.ndarray) -> np.ndarray:
        """Training ids -> raw label ids (uint32), for prediction files."""
        train_ids = np.asarray(train_ids).astype(np.int64, copy=False)
        if train_ids.size and (train_ids.min() < 0 or train_ids.max() >= self.num_classes):
            raise DataError(f"training ids outside 0..{self.num_classes - 1} cannot be unmapped ({self.source})")
        return self.learning_map_inv[train_ids].astype(np.uint32)

    def colourise(self, train_ids: np.ndarray) -> np.ndarray:
        """Training ids -> RGB uint8 picture (``...×3``)."""
        return self.colours_rgb[np.clip(np.asarray(train_ids), 0, self.num_classes - 1)]


def _resource_path(name: str) -> Path:
    return Path(str(resources.files("pyfu_registry.data") / "resources" / f"{name}.yaml"))


def load_label_config(name_or_path: str | Path) -> LabelConfig:
    """Load a shipped configuration by name (``semantic-kitti``, ``pandaset``, ``cityscapes``,
    or a data set name such as ``semantic_kitti``) or a YAML file in the dev-kit format."""
    key = str(name_or_path)
    key = DATASET_LABEL_CONFIG.get(key, key)
    path = Path(key)
    if not (path.suffix in (".yaml", ".yml") or path.exists()):
        path = _resource_path(key)
    return _load(str(path.resolve()) if path.exists() else str(path))


@lru_cache(maxsize=16)
def _load(path: str) -> LabelConfig:
    try:
        with open(path, encoding="utf-8") as handle:
            raw = yaml.safe_load(handle)
    except FileNotFoundError:
        raise DataError(f"{path}: label configuration not found") from None
    except yaml.YAMLError as error:
        raise DataError(f"{path}: not valid YAML ({error})") from None
    try:
        labels = {int(k): str(v) for k, v in raw["labels"].items()}
        learning_map = {int(k): int(v) for k, v in raw["learning_map"].items()}
        inverse = {int(k): int(v) for k, v in raw["learning_map_inv"].items()}
        colour_map = {int(k): [int(c) for c in v] for k, v in raw.get("color_map", {}).items()}
        ignore_map = {int(k): bool(v) for k, v in raw.get("learning_ignore", {}).items()}
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise DataError(f"{path}: label configuration lacks or misformats {error}") from None
    num_classes = max(inverse) + 1
    names = raw.get("class_names") or [labels.get(inverse[i], str(i)) for i in range(num_classes)]
    if len(names) != num_classes or sorted(inverse) != list(range(num_classes)):
        raise DataError(f"{path}: learning_map_inv must cover training ids 0..{len(names) - 1} exactly")
    if max(learning_map.values()) >= num_classes or min(learning_map.values()) < 0:
        raise DataError(f"{path}: learning_map targets a training id outside 0..{num_classes - 1}")
    lookup = np.full(max(learning_map) + 1, _UNKNOWN, dtype=np.int64)
    for raw_id, train_id in learning_map.items():
        lookup[raw_id] = train_id
    inv = np.array([inverse[i] for i in range(num_classes)], dtype=np.int64)
    colours = np.zeros((num_classes, 3), dtype=np.uint8)
    for train_id, raw_id in enumerate(inv):
        colours[train_id] = colour_map.get(int(raw_id), [0, 0, 0])[::-1]  # BGR -> RGB
    ignore = tuple(ignore_map.get(i, i == 0) for i in range(num_classes))
    lookup.setflags(write=False)
    inv.setflags(write=False)
    colours.setflags(write=False)
    return LabelConfig(
        name=str(raw.get("name", Path(path).stem)), source=path, labels=labels, lookup=lookup,
        learning_map_inv=inv, class_names=tuple(str(n) for n in names), colours_rgb=colours, ignore=ignore,
    )
