"""Weighted cross entropy with class weights from label frequencies (paper §IV-A).

The paper prints ``w_c = log(n_c / n)``, which is negative for every class (``n_c < n``); the
intended weighting — rare classes weigh more — is ``w_c = log(n / n_c)``, used here. ``n`` is the
number of labelled pixels (ignore class 0 excluded) of the training split, ``n_c`` those of
class ``c``. Class 0 (ignore) has weight 0; a class absent from the training split (``n_c = 0``)
also gets weight 0 — it has no pixels to weigh, and a weight of 0 keeps a stray label of it
from dominating. Counts are computed once per stage target and cached as JSON.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from collections.abc import Iterable
from pathlib import Path

import torch
import torch.nn.functional as F

from ..data._io import write_text_atomic


def count_labels(labels: Iterable[torch.Tensor], num_classes: int) -> list[int]:
    """Pixel count per training id (``0..num_classes-1``) over an iterable of label tensors."""
    counts = torch.zeros(num_classes, dtype=torch.int64)
    for target in labels:
        target = target.reshape(-1).to(torch.int64)
        target = target[(target >= 0) & (target < num_classes)]
        counts += torch.bincount(target, minlength=num_classes)
    return [int(c) for c in counts]


def log_frequency_weights(counts: list[int]) -> list[float]:
    """``w_c = log(n / n_c)`` for labelled classes ``c >= 1`` with ``n_c > 0``; 0 otherwise."""
    n = sum(counts[1:])
    weights = [0.0] * len(counts)
    for c in range(1, len(counts)):
        if counts[c] > 0 and n > 0:
            weights[c] = math.log(n / counts[c])
    return weights


def cached_class_weights(
    cache: str | Path, key: str, fingerprint: dict, labels: Iterable[torch.Tensor] | None,
    num_classes: int, *, write: bool = True,
) -> list[float]:
    """Class weights for ``key`` from the JSON ``cache`` when its ``fingerprint`` matches, else
    counted from ``labels`` (an iterable, consumed only on a cache miss) and stored."""
    path = Path(cache)
    entries: dict = {}
    if path.is_file():
        try:
            entries = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            entries = {}
    entry = entries.get(key)
    if isinstance(entry, dict) and entry.get("fingerprint") == fingerprint:
        if _entry_intact(entry, num_classes):
            return [float(w) for w in entry["weights"]]
        if write:
            print(f"pyfu: {path}: the class weights of {key!r} do not match their recorded digest (edited?); "
                  "counting them again", file=sys.stderr)
    if labels is None:
        raise ValueError(f"no cached class weights for {key!r} and no labels to count")
    counts = count_labels(labels, num_classes)
    weights = log_frequency_weights(counts)
    entries[key] = {"fingerprint": fingerprint, "counts": counts, "weights": weights,
                    "formula": "w_c = log(n / n_c); class 0 and absent classes 0"}
    entries[key]["digest"] = _entry_digest(entries[key])
    if write:
        write_text_atomic(path, json.dumps(entries, indent=1, sort_keys=True))
    return weights


def _entry_digest(entry: dict) -> str:
    """SHA-256 of a cache entry's fingerprint, counts and weights (what an edit would change)."""
    text = json.dumps([entry.get("fingerprint"), entry.get("counts"), entry.get("weights")], sort_keys=True)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:20]


def _entry_intact(entry: dict, num_classes: int) -> bool:
    """A cache entry whose digest matches and whose weights are its counts' (nothing edited)."""
    try:
        counts, weights = [int(c) for c in entry["counts"]], [float(w) for w in entry["weights"]]
    except (KeyError, TypeError, ValueError):
        return False
    if len(weights) != num_classes or len(counts) != num_classes or entry.get("digest") != _entry_digest(entry):
        return False
    return all(abs(a - b) <= 1e-9 * max(1.0, abs(b)) for a, b in zip(weights, log_frequency_weights(counts)))


def weighted_cross_entropy(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """Weighted mean cross entropy over labelled pixels (class 0 ignored), computed in float32.

    A batch without any labelled pixel gives a zero loss (still connected to the graph) instead
    of ``nan``.
    """
    logits = logits.float()
    if weight is None:
        weight = torch.ones(logits.shape[1], device=logits.device)
        weight[0] = 0.0
    weight = weight.to(logits.device, torch.float32)
    per_pixel = F.cross_entropy(logits, target, weight=weight, ignore_index=0, reduction="sum")
    valid = target != 0
    norm = weight[target.clamp(0, logits.shape[1] - 1)][valid].sum()
    return per_pixel / norm.clamp_min(1e-12)
