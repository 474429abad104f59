"""Confusion-matrix and kNN details the mutation run found untested: torch and 2-D inputs, the
ignore set's bounds, reset/merge, and the kernel's sigma and dtype."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pyfu_registry.metrics import ConfusionMatrix
from pyfu_registry.postprocess import inverse_gaussian_kernel, knn_refine
from test_postprocess import reference_knn


def test_update_takes_torch_tensors_even_with_grad_and_images():
    prediction = torch.tensor([[1.0, 2.0], [2.0, 3.0]], requires_grad=True)  # e.g. straight from a model
    target = torch.tensor([[1, 2], [3, 3]])
    matrix = ConfusionMatrix(4)
    matrix.update(prediction, target)
    expected = np.zeros((4, 4), dtype=np.int64)
    for p, g in [(1, 1), (2, 2), (2, 3), (3, 3)]:
        expected[p, g] += 1
    np.testing.assert_array_equal(matrix.matrix, expected)
    numpy_matrix = ConfusionMatrix(4)
    numpy_matrix.update(np.array([[1, 2], [2, 3]]), np.array([[1, 2], [3, 3]]))  # 2-D arrays are flattened
    np.testing.assert_array_equal(numpy_matrix.matrix, expected)


def test_sizes_must_agree_with_a_message():
    with pytest.raises(ValueError, match="prediction has 3 values, target 2"):
        ConfusionMatrix(4).update(np.array([1, 2, 3]), np.array([1, 2]))


@pytest.mark.parametrize("ignore", [(20,), (-1,), (0, 25)])
def test_ignore_classes_must_be_classes(ignore):
    with pytest.raises(ValueError, match=r"ignore classes .* outside 0\.\.19"):
        ConfusionMatrix(20, ignore=ignore)
    assert ConfusionMatrix(20, ignore=(19,)).include.tolist() == list(range(19))


def test_reset_forgets_and_merge_adds():
    a, b = ConfusionMatrix(3), ConfusionMatrix(3)
    a.update(np.array([1, 2]), np.array([1, 1]))
    b.update(np.array([2, 2, 1]), np.array([2, 2, 1]))
    a.merge(b)
    assert a.matrix[1, 1] == 2 and a.matrix[2, 1] == 1 and a.matrix[2, 2] == 2 and a.matrix.sum() == 5
    assert b.matrix.sum() == 3  # the other matrix is left as it was
    a.reset()
    assert a.matrix.sum() == 0 and a.matrix.shape == (3, 3)
    a.update(np.array([1]), np.array([1]))
    assert a.matrix.sum() == 1


@pytest.mark.parametrize("sigma", [0.5, 2.0])
def test_kernel_follows_sigma(sigma):
    search = 5
    c = (search - 1) / 2
    g = np.array([[math.exp(-((i - c) ** 2 + (j - c) ** 2) / (2 * sigma**2)) for j in range(search)]
                  for i in range(search)])
    expected = (1 - g / g.sum()).reshape(-1)
    np.testing.assert_allclose(inverse_gaussian_kernel(search, sigma).numpy(), expected, rtol=1e-6)
    rng = np.random.default_rng(int(sigma * 10))
    h, w, n, nc = 6, 16, 120, 5
    px, py = rng.integers(0, w, n), rng.integers(0, h, n)
    unproj = rng.uniform(0.5, 4, n).astype(np.float32)
    proj_range = rng.uniform(0.5, 4, (h, w)).astype(np.float32)
    labels = rng.integers(0, nc, (h, w))
    got = knn_refine(torch.from_numpy(proj_range), torch.from_numpy(unproj), torch.from_numpy(labels),
                     torch.from_numpy(px), torch.from_numpy(py), num_classes=nc, sigma=sigma)
    want = reference_knn(proj_range, unproj, labels, px, py, nc, 5, 5, sigma, 1.0)
    np.testing.assert_array_equal(got.numpy(), want)


def test_kernel_in_the_requested_dtype():
    assert inverse_gaussian_kernel(3, 1.0, dtype=torch.float64).dtype == torch.float64
    assert inverse_gaussian_kernel(3, 1.0).dtype == torch.float32
