"""kNN post-processing against a loop-based reference and hand-checked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pyfu_registry.postprocess import knn_refine


def reference_knn(proj_range, unproj_range, proj_labels, px, py, num_classes, k, search, sigma, cutoff):
    """Point by point, straight from the description of RangeNet++'s kNN."""
    h, w = proj_range.shape
    pad = search // 2
    c = (search - 1) / 2
    g = np.array([[math.exp(-((i - c) ** 2 + (j - c) ** 2) / (2 * sigma**2)) for j in range(search)]
                  for i in range(search)], dtype=np.float64)
    weight = 1 - g / g.sum()
    out = []
    for n in range(len(px)):
        cands = []
        for i in range(search):
            for j in range(search):
                y, x = py[n] - pad + i, px[n] - pad + j
                if (i, j) == (pad, pad):
                    r, lab = unproj_range[n], proj_labels[py[n], px[n]]
                elif 0 <= y < h and 0 <= x < w:
                    r, lab = proj_range[y, x], proj_labels[y, x]
                    if r < 0:
                        r = math.inf
                else:
                    r, lab = 0.0, 0  # zero padding
                cands.append((abs(r - unproj_range[n]) * weight[i, j], lab))
        cands.sort(key=lambda t: t[0])
        votes = np.zeros(num_classes + 1)
        for d, lab in cands[:k]:
            votes[num_classes if (cutoff > 0 and d > cutoff) else lab] += 1
        out.append(int(np.argmax(votes[1:num_classes])) + 1)
    return np.array(out)


def test_matches_reference_on_random_scene():
    rng = np.random.default_rng(0)
    h, w, n, nc = 8, 24, 300, 6
    px = rng.integers(0, w, n)
    py = rng.integers(0, h, n)
    unproj = rng.uniform(1, 6, n)
    proj_range = np.full((h, w), -1.0)
    proj_range[py, px] = unproj  # some pixel winners; others stay empty
    proj_range[rng.random((h, w)) < 0.1] = -1.0
    proj_labels = rng.integers(0, nc, (h, w))
    got = knn_refine(torch.tensor(proj_range, dtype=torch.float32), torch.tensor(unproj, dtype=torch.float32),
                     torch.tensor(proj_labels), torch.tensor(px), torch.tensor(py), num_classes=nc)
    want = reference_knn(proj_range.astype(np.float32), unproj.astype(np.float32), proj_labels, px, py,
                         nc, 5, 5, 1.0, 1.0)
    assert got.dtype == torch.int64
    np.testing.assert_array_equal(got.numpy(), want)


@pytest.mark.parametrize("k,search,cutoff", [(3, 3, 0.5), (7, 5, 0.0), (9, 7, 2.0)])
def test_matches_reference_other_parameters(k, search, cutoff):
    rng = np.random.default_rng(k)
    h, w, n, nc = 6, 16, 150, 4
    px, py = rng.integers(0, w, n), rng.integers(0, h, n)
    unproj = rng.uniform(0.5, 4, n).astype(np.float32)
    proj_range = rng.uniform(0.5, 4, (h, w)).astype(np.float32)
    proj_range[rng.random((h, w)) < 0.2] = -1.0
    proj_labels = rng.integers(0, nc, (h, w))
    got = knn_refine(torch.from_numpy(proj_range), torch.from_numpy(unproj), torch.from_numpy(proj_labels),
                     torch.from_numpy(px), torch.from_numpy(py), num_classes=nc, k=k, search=search, cutoff=cutoff)
    want = reference_knn(proj_range, unproj, proj_labels, px, py, nc, k, search, 1.0, cutoff)
    np.testing.assert_array_equal(got.numpy(), want)


def test_hand_checked_cases():
    # 1 x 5 strip; the occluded point (range 5) sits in the middle pixel, which the near point won
    proj_range = torch.tensor([[5.0, 5.1, 1.0, 4.9, 5.2]])
    labels = torch.tensor([[2, 2, 1, 2, 2]])
    px, py = torch.tensor([2, 2]), torch.tensor([0, 0])
    unproj = torch.tensor([1.0, 5.0])
    out = knn_refine(proj_range, unproj, labels, px, py, num_classes=3)
    # the near point keeps its own label 1 (its neighbours lie > cutoff away or are padding),
    # the far point takes label 2 from its similar-range neighbours
    assert out.tolist() == [1, 2]


def test_ignore_votes_dropped_and_no_vote_gives_class_1():
    proj_range = torch.tensor([[3.0, 3.0, 3.0]])
    labels = torch.tensor([[0, 0, 2]])
    # point at column 1: the 3 nearest (same range) carry labels 0, 0 and 2; padding rows are
    # beyond the cutoff; the two 0 votes are dropped and 2 wins
    out = knn_refine(proj_range, torch.tensor([3.0]), labels, torch.tensor([1]), torch.tensor([0]),
                     num_classes=3, k=3, search=3)
    assert out.tolist() == [2]
    # every neighbour is ignore or empty: the reference's argmax over zeros yields class 1
    proj_range = torch.tensor([[3.0, -1.0, -1.0]])
    out = knn_refine(proj_range, torch.tensor([3.0]), torch.tensor([[0, 2, 2]]), torch.tensor([0]),
                     torch.tensor([0]), num_classes=3, k=3, search=3)
    assert out.tolist() == [1]


def test_rejects_even_window():
    with pytest.raises(ValueError):
        knn_refine(torch.zeros(2, 2), torch.zeros(1), torch.zeros(2, 2, dtype=torch.long), torch.zeros(1),
                   torch.zeros(1), num_classes=3, search=4)
