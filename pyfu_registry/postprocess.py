"""kNN post-processing of range-view labels (RangeNet++): labels for every 3D point, not just pixel winners.

For each point, the ``search x search`` window of the range image around its pixel is compared
with the point's own range; the ``k`` closest ranges (weighted by an inverted Gaussian of the
window position) vote with their pixels' labels. Semantics follow RangeNet++'s
``postproc/KNN.py``, including its corner cases (see :func:`knn_refine`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def inverse_gaussian_kernel(search: int, sigma: float, device=None, dtype=torch.float32) -> torch.Tensor:
    """``1 - g`` for the normalised ``search x search`` Gaussian ``g`` (flattened row-major, length search^2)."""
    # float32 like the reference, so weighted distances (and cutoff decisions) agree with it.
    coords = torch.arange(search, dtype=torch.float32)
    centre = (search - 1) / 2.0
    d2 = (coords[:, None] - centre) ** 2 + (coords[None, :] - centre) ** 2
    g = torch.exp(-d2 / (2.0 * sigma**2)) / (2.0 * math.pi * sigma**2)
    g = g / g.sum()
    return (1.0 - g).reshape(-1).to(device=device, dtype=dtype)


@torch.no_grad()
def knn_refine(
    proj_range: torch.Tensor,
    unproj_range: torch.Tensor,
    proj_labels: torch.Tensor,
    px: torch.Tensor,
    py: torch.Tensor,
    *,
    num_classes: int,
    k: int = 5,
    search: int = 5,
    sigma: float = 1.0,
    cutoff: float = 1.0,
) -> torch.Tensor:
    """Per-point labels (int64, ``N``) from range-view labels ``H x W`` by kNN voting (one scan).

    ``num_classes`` counts the ignore class 0 (20 for SemanticKITTI). As in RangeNet++:
    empty pixels (range < 0) never become neighbours; the window outside the image is zero
    padding (range 0, label 0); the point's own pixel takes the point's own range; neighbours
    farther than ``cutoff`` (weighted) are dropped when ``cutoff > 0``; votes for class 0 are
    dropped, and a point with no remaining vote gets class 1 (argmax of an all-zero count).
    """
    if search % 2 == 0:
        raise ValueError(f"search window must be odd, got {search}")
    if k > search * search:
        raise ValueError(f"k={k} exceeds the {search}x{search} window")
    device = proj_range.device
    dtype = proj_range.dtype if proj_range.is_floating_point() else torch.float32
    height, width = proj_range.shape
    pad = (search - 1) // 2
    px = px.to(device=device, dtype=torch.long).reshape(-1)
    py = py.to(device=device, dtype=torch.long).reshape(-1)
    unproj_range = unproj_range.to(device=device, dtype=dtype).reshape(-1)
    n = px.shape[0]

    # Zero padding, as F.unfold pads: out-of-image neighbours have range 0 and label 0.
    # Empty pixels (-1) must never be chosen: make them infinitely far, once on the image.
    rng = proj_range.to(dtype)
    rng = torch.where(rng < 0, torch.full_like(rng, float("inf")), rng)
    rng = F.pad(rng[None, None], (pad, pad, pad, pad), value=0.0)[0, 0].reshape(-1)
    lab = F.pad(proj_labels.to(device=device, dtype=torch.long)[None, None], (pad, pad, pad, pad), value=0)
    lab = lab.reshape(-1)
    # Gather each point's window directly (N x search^2, row-major) instead of unfolding the
    # whole image: the window of padded pixel (py, px) starts at (py, px) in padded coordinates.
    padded_width = width + 2 * pad
    offsets = torch.arange(search, device=device)
    window_offsets = (offsets[:, None] * padded_width + offsets[None, :]).reshape(1, -1)
    flat = (py * padded_width + px)[:, None] + window_offsets
    window_range = rng[flat]

    centre = (search * search - 1) // 2
    window_range[:, centre] = unproj_range
    distance = (window_range - unproj_range[:, None]).abs_().mul_(inverse_gaussian_kernel(search, sigma, device, dtype))

    knn_distance, knn_idx = distance.topk(k, dim=1, largest=False, sorted=False)
    # Labels are needed for the k winners only.
    knn_label = lab[torch.gather(flat, 1, knn_idx)]
    if cutoff > 0:
        # The extra class num_classes collects the neighbours beyond the cutoff; it never wins.
        knn_label = torch.where(knn_distance > cutoff, torch.full_like(knn_label, num_classes), knn_label)

    votes = torch.zeros(n, num_classes + 1, device=device, dtype=dtype)
    votes.scatter_add_(1, knn_label, torch.ones_like(knn_label, dtype=dtype))
    # Neither the ignore class 0 nor the cutoff class may win.
    return votes[:, 1:num_classes].argmax(dim=1) + 1
