"""Confusion matrix, IoU and accuracy with the SemanticKITTI dev kit's definitions (``np_ioueval.py``).

One matrix is accumulated over every scan of a split (never averaged per scan). Points whose
ground truth is an ignore class are removed; a *prediction* of an ignore class on a labelled
point still counts as a miss of the ground-truth class. ``IoU = TP / (TP + FP + FN + 1e-15)``
and the mean runs over all non-ignored classes, so a class absent from both ground truth and
prediction contributes 0.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

EPS = 1e-15


def predicted_classes(logits: Any) -> Any:
    """Class ids from ``B x K x ...`` logits with the ignore class (id 0) never predicted: the
    argmax over ids 1..K-1. The models keep an ignore logit (trained only downwards by the loss,
    which skips ignore pixels); masking it here makes every prediction one of the real classes,
    as the authors' 19-logit classifier does."""
    return logits[:, 1:].argmax(1) + 1


def _as_numpy(values: Any) -> np.ndarray:
    """Accept numpy arrays, torch tensors (any device) and sequences; flatten to int64."""
    if hasattr(values, "detach"):
        values = values.detach().cpu().numpy()
    return np.asarray(values).reshape(-1).astype(np.int64, copy=False)


class ConfusionMatrix:
    """``matrix[pred, gt]`` counts (int64) over everything passed to :meth:`update`."""

    def __init__(self, num_classes: int, ignore: Iterable[int] = (0,)) -> None:
        self.num_classes = int(num_classes)
        self.ignore = tuple(sorted({int(i) for i in ignore}))
        if any(not 0 <= i < self.num_classes for i in self.ignore):
            raise ValueError(f"ignore classes {self.ignore} outside 0..{self.num_classes - 1}")
        self.include = np.array([c for c in range(self.num_classes) if c not in self.ignore], dtype=np.int64)
        self.matrix = np.zeros((self.num_classes, self.num_classes), dtype=np.int64)

    def reset(self) -> None:
        """Forget everything accumulated."""
        self.matrix[...] = 0

    def update(self, prediction: Any, target: Any) -> None:
        """Add one scan (or batch): predicted and ground-truth training ids of the same points."""
        pred, gt = _as_numpy(prediction), _as_numpy(target)
        if pred.shape != gt.shape:
            raise ValueError(f"prediction has {pred.size} values, target {gt.size}")
        if pred.size == 0:
            return
        lo, hi = min(pred.min(), gt.min()), max(pred.max(), gt.max())
        if lo < 0 or hi >= self.num_classes:
            raise ValueError(f"class ids must lie in 0..{self.num_classes - 1}, got {lo}..{hi}")
        # bincount of the flat (pred, gt) index: same counts as np.add.at, much faster.
        counts = np.bincount(pred * self.num_classes + gt, minlength=self.num_classes**2)
        self.matrix += counts.reshape(self.num_classes, self.num_classes)

    def merge(self, other: ConfusionMatrix) -> None:
        """Add another matrix (e.g. from another process)."""
        self.matrix += other.matrix

    def stats(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-class (TP, FP, FN), with the ground-truth columns of ignore classes removed."""
        conf = self.matrix.copy()
        conf[:, list(self.ignore)] = 0
        tp = np.diag(conf).copy()
        fp = conf.sum(axis=1) - tp
        fn = conf.sum(axis=0) - tp
        return tp, fp, fn

    def iou(self) -> np.ndarray:
        """IoU of every class (``num_classes`` floats; ignore classes read 0)."""
        tp, fp, fn = self.stats()
        return tp / (tp + fp + fn + EPS)

    def miou(self) -> float:
        """Mean IoU over the included (non-ignored) classes."""
        return float(self.iou()[self.include].mean())

    def accuracy(self) -> float:
        """Dev-kit accuracy: TP over points predicted as an included class on labelled points."""
        tp, fp, _ = self.stats()
        return float(tp.sum() / (tp[self.include].sum() + fp[self.include].sum() + EPS))

    def per_class(self, class_names: Sequence[str]) -> dict[str, float]:
        """``{name: IoU}`` for the included classes, in training-id order."""
        iou = self.iou()
        return {class_names[c]: float(iou[c]) for c in self.include}

    @property
    def num_points(self) -> int:
        """Points accumulated whose ground truth is not ignored."""
        return int(self.matrix[:, self.include].sum())
