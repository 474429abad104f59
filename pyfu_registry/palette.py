"""Class colours for pictures: the data set's palette (the SemanticKITTI dev kit's), with the
classes it draws nearly alike (person / traffic-sign, road / bicyclist, motorcyclist /
other-ground ...) given distinct colours, so that a legend can be read."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

#: Two class colours closer than this (:func:`colour_distance`, 0 .. about 765) count as alike.
MIN_DISTANCE = 150.0
#: Classes whose palette colour is kept first (what readers of SemanticKITTI pictures know).
KEEP_FIRST = ("road", "car", "person", "building", "vegetation", "sidewalk", "terrain", "parking")
#: Replacement candidates: a coarse RGB grid, tried in this order.
CANDIDATES = np.array(list(itertools.product((0, 85, 170, 255), repeat=3)), dtype=np.float64)


def colour_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """How different two RGB colours look: the "redmean" weighted RGB distance (green counts most,
    red and blue by the mean red), a cheap stand-in for a perceptual distance; broadcasts."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    red = (a[..., 0] + b[..., 0]) / 2
    d = a - b
    return np.sqrt((2 + red / 256) * d[..., 0] ** 2 + 4 * d[..., 1] ** 2 + (2 + (255 - red) / 256) * d[..., 2] ** 2)


def distinct_colours(colours_rgb: np.ndarray, names: tuple[str, ...], min_distance: float = MIN_DISTANCE) -> np.ndarray:
    """``colours_rgb`` (one per training class, class 0 the ignore class) with each colour too close
    to an earlier-kept one replaced by the candidate farthest from every other colour. Classes of
    :data:`KEEP_FIRST` keep theirs first; the others follow in training-id order."""
    colours = np.asarray(colours_rgb, dtype=np.float64).copy()
    order = [0] + sorted(range(1, len(names)), key=lambda i: (names[i] not in KEEP_FIRST,
                                                               KEEP_FIRST.index(names[i]) if names[i] in KEEP_FIRST else i))
    kept: list[int] = []
    for index in order:
        taken = colours[kept]
        if kept and colour_distance(taken, colours[index]).min() < min_distance:
            pending = colours[[i for i in order if i not in kept and i != index]]
            others = np.concatenate([taken, pending]) if len(pending) else taken
            distances = colour_distance(CANDIDATES[:, None, :], others[None, :, :]).min(axis=1)
            colours[index] = CANDIDATES[int(np.argmax(distances))]
        kept.append(index)
    return colours.astype(np.uint8)


_CACHE: dict[tuple[str, str], np.ndarray] = {}


def picture_colours(labels: Any) -> np.ndarray:
    """The picture palette of a label configuration (cached per configuration)."""
    key = (labels.name, str(labels.source))
    if key not in _CACHE:
        _CACHE[key] = distinct_colours(labels.colours_rgb, labels.class_names)
        _CACHE[key].setflags(write=False)
    return _CACHE[key]


def colourise(labels: Any, train_ids: np.ndarray) -> np.ndarray:
    """Training ids -> RGB uint8 picture in the picture palette."""
    colours = picture_colours(labels)
    return colours[np.clip(np.asarray(train_ids), 0, len(colours) - 1)]
