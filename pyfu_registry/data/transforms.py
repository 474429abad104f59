"""Augmentations that keep lidar, camera and projection mapping consistent, and camera-pretraining ones.

**Horizontal flip (fusion).** Flipping mirrors the scene left-right: range-view columns reverse
(``c -> W - 1 - c``, which is where a point with ``y -> -y`` projects for an x-forward sensor)
and the lateral channel is negated (``y``; ``x`` for PandaSet's Pandar64, forward on -y); the
camera image flips and every point's continuous pixel column becomes ``u -> W_img - u``.
The data sets flip *before* building the projection mapping (:func:`flip_projection`,
:func:`flip_camera`), so the mapping is rebuilt over the fixed overlap crop from the flipped point
positions and stays exact for any crop: every range pixel still samples the camera pixel that
shows its own point. A crop that is not centred in the range image then sees, after flipping,
part of the view outside the camera's field of view (empty mapping cells) — correct, only less
overlap.

:func:`flip_fusion_sample` flips an already built sample instead: it mirrors the mapping over its
width and negates ``u``, which is only valid when the crop is centred horizontally
(``2 * left + width == W``, true for the synthetic demo crop); otherwise it raises. The
SemanticKITTI crop (485 columns of 2048) cannot be centred exactly, which is why the data sets
use the point-level flip.

**Camera pretraining** (paper §IV-A): flip, Gaussian blur, random crop (e.g. 300 × 600) and a
rotation drawn from ±5°; labels are resampled nearest-neighbour and filled with ignore (0).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import cv2
import numpy as np
import torch

from ..errors import DataError
from ..geometry.spherical import SphericalProjection, lateral_axis
from ..specs import Crop
from . import _io  # noqa: F401 - OpenCV single-threaded (see _io), also when transforms are used alone

#: ImageNet statistics (RGB) for camera-image normalisation.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: uint8 fill colour for padded / rotated-in camera pixels: the ImageNet mean, i.e. 0 after normalisation.
PAD_COLOUR = tuple(int(round(m * 255)) for m in IMAGENET_MEAN)


# ---------------------------------------------------------------- fusion (point level, any crop)

def flip_projection(proj: SphericalProjection, forward: str = "+x") -> SphericalProjection:
    """The projection of the left-right mirrored scan: columns reversed, the lateral coordinate
    negated (``y`` for an x-forward sensor, ``x`` for PandaSet's Pandar64, forward on -y)."""
    width = proj.width
    images = proj.images[:, :, ::-1].copy()
    channel = 1 + lateral_axis(forward)  # images: range, x, y, z, remission
    np.negative(images[channel], out=images[channel], where=proj.mask[:, ::-1])
    return replace(
        proj,
        proj_x=(width - 1 - proj.proj_x).astype(np.int64),
        index_image=proj.index_image[:, ::-1].copy(),
        images=images,
        mask=proj.mask[:, ::-1].copy(),
    )


def flip_pixels(pixels_uv: np.ndarray, width: int) -> np.ndarray:
    """Continuous pixel positions in an image ``width`` wide, mirrored: ``u -> W - u`` (a copy)."""
    uv = np.array(pixels_uv, dtype=np.float64, copy=True)
    uv[:, 0] = width - uv[:, 0]
    return uv


def flip_camera(image: np.ndarray, pixels_uv: np.ndarray, labels: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Mirror a camera image (H × W × C) and the points' continuous pixel positions (``u -> W - u``)."""
    flipped_labels = None if labels is None else labels[:, ::-1].copy()
    return image[:, ::-1].copy(), flip_pixels(pixels_uv, image.shape[1]), flipped_labels


# ---------------------------------------------------------------- fusion (built sample, centred crop)

def check_centred(crop: Crop, range_width: int) -> None:
    """Raise ``ValueError`` unless ``crop`` is centred horizontally in a range view ``range_width`` wide."""
    if 2 * crop.left + crop.width != range_width:
        raise ValueError(
            f"flipping a built sample needs a horizontally centred crop (2*left + width == {range_width}); "
            f"{crop} is not: flip before building the mapping (flip_projection / flip_camera) instead"
        )


def flip_fusion_sample(sample: dict, crop: Crop, range_width: int,
                       means: Sequence[float], stds: Sequence[float], forward: str = "+x") -> dict:
    """Flip one built sample (the per-sample dict of docs/architecture.md) left-right.

    The normalised lateral channel (``y``; ``x`` when ``forward`` is on the y axis) is mirrored as
    ``y_n -> -y_n - 2 mean_y / std_y`` on non-empty pixels (those with a point: ``range_image``
    not all zero). Needs a centred ``crop``.
    """
    check_centred(crop, range_width)
    out = dict(sample)
    rv = sample["range_image"].flip(-1).clone()
    filled = rv.abs().sum(0) > 0
    c = 1 + lateral_axis(forward)  # channels: range, x, y, z, remission
    rv[c] = torch.where(filled, -rv[c] - 2.0 * float(means[c]) / float(stds[c]), rv[c])
    out["range_image"] = rv
    out["range_labels"] = sample["range_labels"].flip(-1)
    if "proj_x" in sample:
        out["proj_x"] = range_width - 1 - sample["proj_x"]
    for key in ("camera_image", "camera_labels"):
        if key in sample:
            out[key] = sample[key].flip(-1)
    if "mapping" in sample:
        mapping = sample["mapping"].flip(-1).clone()
        mapping[0] = -mapping[0] * mapping[2]
        out["mapping"] = mapping
    return out


# ---------------------------------------------------------------- lidar stage

def random_range_crop(height: int, width: int, crop_hw: Sequence[int], rng: np.random.Generator) -> Crop:
    """A random window of ``crop_hw`` in a ``height × width`` range view (whole axis when larger)."""
    ch, cw = min(int(crop_hw[0]), height), min(int(crop_hw[1]), width)
    top = int(rng.integers(0, height - ch + 1))
    left = int(rng.integers(0, width - cw + 1))
    return Crop(top, left, ch, cw)


# ---------------------------------------------------------------- camera

def fit_camera(image: np.ndarray, labels: np.ndarray | None, size_hw: Sequence[int]
               ) -> tuple[np.ndarray, np.ndarray | None]:
    """Bring an image (and labels) to ``size_hw`` deterministically: anchored at the top-left
    corner, extra rows / columns cut at the bottom / right, missing ones padded there (image with
    :data:`PAD_COLOUR`, labels with ignore 0). Pixel coordinates of the kept part do not change,
    so calibration and projected points stay valid."""
    h, w = int(size_hw[0]), int(size_hw[1])
    image = image[:h, :w]
    pad_h, pad_w = h - image.shape[0], w - image.shape[1]
    if pad_h or pad_w:
        image = cv2.copyMakeBorder(image, 0, pad_h, 0, pad_w, cv2.BORDER_CONSTANT, value=PAD_COLOUR)
    if labels is not None:
        labels = labels[:h, :w]
        if pad_h or pad_w:
            labels = np.pad(labels, ((0, pad_h), (0, pad_w)), constant_values=0)
    return np.ascontiguousarray(image), labels


#: How much smaller than ``data.camera_image`` an image may be and still be padded (per side): the
#: sizes of KITTI's sequences differ by up to 16 columns / 6 rows (about 1.6 %).
MAX_PAD_FRACTION = 0.02


def check_camera_size(shape_hw: Sequence[int], size_hw: Sequence[int], source: object) -> None:
    """Refuse an image more than :data:`MAX_PAD_FRACTION` smaller than the recipe's camera size in
    either direction (padding it would invent most of the picture); a larger one is cut (documented)."""
    (h, w), (want_h, want_w) = (int(shape_hw[0]), int(shape_hw[1])), (int(size_hw[0]), int(size_hw[1]))
    if h < want_h * (1 - MAX_PAD_FRACTION) or w < want_w * (1 - MAX_PAD_FRACTION):
        raise DataError(f"{source}: camera image is {h}x{w} (HxW), smaller than the recipe's data.camera_image "
                        f"{want_h}x{want_w} by more than {MAX_PAD_FRACTION:.0%}; set data.camera_image to the "
                        "images' size or regenerate the data")


def augment_camera(image: np.ndarray, labels: np.ndarray, rng: np.random.Generator, *,
                   flip: float = 0.0, blur: float = 0.0, crop: Sequence[int] | None = None,
                   rotation_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-pretraining augmentation of an RGB uint8 image and its training ids (0 = ignore)."""
    if flip and rng.random() < flip:
        image, labels = image[:, ::-1], labels[:, ::-1]
    if rotation_deg:
        angle = float(rng.uniform(-rotation_deg, rotation_deg))
        h, w = labels.shape
        matrix = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), angle, 1.0)
        image = cv2.warpAffine(np.ascontiguousarray(image), matrix, (w, h), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=PAD_COLOUR)
        labels = cv2.warpAffine(np.ascontiguousarray(labels).astype(np.uint16), matrix, (w, h),
                                flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.int64)
    if blur and rng.random() < blur:
        image = cv2.GaussianBlur(np.ascontiguousarray(image), (0, 0), sigmaX=float(rng.uniform(0.5, 2.0)))
    if crop is not None:
        ch, cw = int(crop[0]), int(crop[1])
        h, w = labels.shape
        top = int(rng.integers(0, max(h - ch, 0) + 1))
        left = int(rng.integers(0, max(w - cw, 0) + 1))
        image, labels = fit_camera(image[top:, left:], labels[top:, left:], (ch, cw))
    return np.ascontiguousarray(image), np.ascontiguousarray(labels)


def normalise_camera(image: np.ndarray) -> torch.Tensor:
    """RGB uint8 ``H × W × 3`` -> ImageNet-normalised float32 ``3 × H × W``."""
    scale = (1.0 / (255.0 * np.asarray(IMAGENET_STD, dtype=np.float32)))
    offset = -np.asarray(IMAGENET_MEAN, dtype=np.float32) / np.asarray(IMAGENET_STD, dtype=np.float32)
    chw = np.empty((3, *image.shape[:2]), dtype=np.float32)
    for c in range(3):
        np.multiply(image[:, :, c], scale[c], out=chw[c], casting="unsafe")
        chw[c] += offset[c]
    return torch.from_numpy(chw)


def augment_options(augment: Mapping | None) -> dict:
    """Normalise an augmentation dict (keys of a training stage: ``flip``, ``crop``, ``blur``,
    ``rotation_deg``); unknown keys are an error so typos do not silently disable augmentation."""
    allowed = {"flip": 0.0, "crop": None, "blur": 0.0, "rotation_deg": 0.0}
    options = dict(allowed)
    for key, value in dict(augment or {}).items():
        if key not in allowed:
            raise ValueError(f"unknown augmentation {key!r}; known: {sorted(allowed)}")
        options[key] = value
    return options
