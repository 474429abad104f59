"""Confusion matrix / IoU with the SemanticKITTI dev kit definitions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pyfu_registry.metrics import ConfusionMatrix


def devkit_reference(preds, gts, n, ignore):
    """np.add.at matrix and the dev kit formulas, written out."""
    conf = np.zeros((n, n), dtype=np.int64)
    for p, g in zip(preds, gts):
        np.add.at(conf, (p, g), 1)
    conf[:, ignore] = 0
    tp = np.diag(conf)
    fp, fn = conf.sum(1) - tp, conf.sum(0) - tp
    iou = tp / (tp + fp + fn + 1e-15)
    include = [c for c in range(n) if c not in ignore]
    return iou, iou[include].mean(), tp.sum() / (tp[include].sum() + fp[include].sum() + 1e-15)


def test_hand_checked_iou():
    cm = ConfusionMatrix(4)
    gt = np.array([1, 1, 1, 2, 2, 0, 0])
    pred = np.array([1, 0, 2, 2, 2, 1, 3])
    cm.update(pred, gt)
    iou = cm.iou()
    # class 1: TP 1; FN 2 (the 0-prediction counts as a miss, the 2-prediction too); FP 0
    # (the prediction 1 on the gt-0 point is removed with that point)
    assert iou[1] == pytest.approx(1 / 3)
    # class 2: TP 2, FP 1 (from gt 1), FN 0
    assert iou[2] == pytest.approx(2 / 3)
    # class 3: absent from gt; its only prediction sits on an ignored point -> 0, and it counts in the mean
    assert iou[3] == 0
    assert cm.miou() == pytest.approx((1 / 3 + 2 / 3 + 0) / 3)
    # dev kit accuracy: TP / (predictions of included classes on labelled points) = 3 / 4
    assert cm.accuracy() == pytest.approx(3 / 4)
    assert cm.num_points == 5
    assert cm.per_class(["unlabeled", "car", "road", "pole"]) == pytest.approx(
        {"car": 1 / 3, "road": 2 / 3, "pole": 0.0})


def test_accumulates_over_scans_not_averaged():
    cm = ConfusionMatrix(3)
    cm.update([1, 1], [1, 1])          # scan 1: class 1 perfect (IoU 1)
    cm.update([2] * 8, [1] * 8)        # scan 2: class 1 all wrong (IoU 0)
    # pooled: TP 2, FN 8 -> 0.2, not the per-scan average 0.5
    assert cm.iou()[1] == pytest.approx(0.2)


def test_matches_devkit_formula_and_accepts_torch():
    rng = np.random.default_rng(0)
    n = 20
    scans = [(rng.integers(0, n, 500), rng.integers(0, n, 500)) for _ in range(5)]
    cm = ConfusionMatrix(n)
    for i, (p, g) in enumerate(scans):
        cm.update(torch.from_numpy(p) if i % 2 else p, torch.from_numpy(g))
    iou, miou, acc = devkit_reference([p for p, _ in scans], [g for _, g in scans], n, [0])
    np.testing.assert_allclose(cm.iou(), iou)
    assert cm.miou() == pytest.approx(miou)
    assert cm.accuracy() == pytest.approx(acc)
    assert cm.matrix.dtype == np.int64


def test_rejects_out_of_range_and_shape_mismatch():
    cm = ConfusionMatrix(3)
    with pytest.raises(ValueError):
        cm.update([3], [1])
    with pytest.raises(ValueError):
        cm.update([1, 2], [1])


def test_predicted_classes_never_returns_the_ignore_class() -> None:
    """The ignore logit (id 0) is masked at argmax: even where it is the largest, the best real class wins."""
    import torch

    from pyfu_registry.metrics import predicted_classes

    logits = torch.tensor([[9.0, 1.0, 3.0], [9.0, 4.0, 2.0]]).T.reshape(1, 3, 2)  # B x K x N
    assert predicted_classes(logits).tolist() == [[2, 1]]
    assert logits.argmax(1).tolist() == [[0, 0]]
