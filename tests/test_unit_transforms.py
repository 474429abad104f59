"""The augmentations by hand: the point-level flip (columns, lateral channel, only where a point
is), the built-sample flip's normalised-channel formula and mapping, crops, the camera fit,
the size check's threshold, camera pretraining's flip / rotation / crop, and normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pyfu_registry.errors import DataError
from pyfu_registry.geometry.spherical import spherical_projection
from pyfu_registry.specs import Crop
from pyfu_registry.data.transforms import (IMAGENET_MEAN, IMAGENET_STD, PAD_COLOUR, augment_camera, augment_options,
                                           check_camera_size, check_centred, fit_camera, flip_camera,
                                           flip_fusion_sample, flip_pixels, flip_projection, normalise_camera,
                                           random_range_crop)


def _projection(forward: str = "+x"):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(400, 3)) * np.array([8.0, 8.0, 0.5])
    return spherical_projection(points, rng.random(400).astype(np.float32), height=8, width=32, fov_up=10.0,
                                fov_down=-10.0, forward=forward)


@pytest.mark.parametrize("forward, lateral", [("+x", 2), ("-y", 1)])
def test_flip_projection_mirrors_columns_and_negates_the_lateral_channel_where_a_point_is(forward, lateral) -> None:
    proj = _projection(forward)
    flipped = flip_projection(proj, forward)
    assert np.array_equal(flipped.mask, proj.mask[:, ::-1])
    assert np.array_equal(flipped.index_image, proj.index_image[:, ::-1])
    assert np.array_equal(flipped.proj_x, 31 - proj.proj_x) and np.array_equal(flipped.proj_y, proj.proj_y)
    for channel in range(5):
        mirrored = proj.images[channel][:, ::-1]
        expected = np.where(flipped.mask, -mirrored, mirrored) if channel == lateral else mirrored
        assert np.array_equal(flipped.images[channel], expected), channel
    assert proj.images[lateral][proj.mask].any()  # the lateral channel had values to negate
    assert flip_projection(flipped, forward).images.tobytes() == proj.images.tobytes()  # its own inverse


def test_flip_pixels_and_camera() -> None:
    uv = np.array([[0.0, 1.0], [2.5, 3.0], [10.0, 0.0]])
    assert np.array_equal(flip_pixels(uv, 10), [[10.0, 1.0], [7.5, 3.0], [0.0, 0.0]])
    assert uv[1, 0] == 2.5  # a copy
    image = np.arange(2 * 4 * 3, dtype=np.uint8).reshape(2, 4, 3)
    labels = np.arange(8).reshape(2, 4)
    flipped, pixels, flipped_labels = flip_camera(image, uv, labels)
    assert np.array_equal(flipped, image[:, ::-1]) and np.array_equal(flipped_labels, labels[:, ::-1])
    assert np.array_equal(pixels[:, 0], 4 - uv[:, 0]) and np.array_equal(pixels[:, 1], uv[:, 1])
    assert flip_camera(image, uv)[2] is None


def test_the_built_sample_flip_needs_a_centred_crop_and_mirrors_the_normalised_channel() -> None:
    check_centred(Crop(0, 2, 3, 4), 8)
    with pytest.raises(ValueError, match=r"2\*left \+ width == 8"):
        check_centred(Crop(0, 1, 3, 4), 8)
    means, stds = [1.0, 2.0, 3.0, 4.0, 5.0], [1.0, 1.0, 2.0, 1.0, 1.0]
    rv = torch.arange(5 * 2 * 8, dtype=torch.float32).reshape(5, 2, 8) + 1
    rv[:, 0, 0] = 0  # an empty pixel: left as it is
    mapping = torch.zeros(3, 3, 4)
    mapping[0] = torch.arange(12, dtype=torch.float32).reshape(3, 4) / 10
    mapping[1] = 0.5
    mapping[2, :, 1:] = 1.0
    sample = {"range_image": rv, "range_labels": torch.arange(16).reshape(2, 8), "proj_x": torch.tensor([0, 7, 3]),
              "camera_image": torch.arange(6.0).reshape(1, 2, 3), "mapping": mapping}
    out = flip_fusion_sample(sample, Crop(0, 2, 3, 4), 8, means, stds)
    mirrored = rv.flip(-1)
    filled = mirrored.abs().sum(0) > 0
    assert torch.equal(out["range_image"][2], torch.where(filled, -mirrored[2] - 2 * 3.0 / 2.0, mirrored[2]))
    assert torch.equal(out["range_image"][[0, 1, 3, 4]], mirrored[[0, 1, 3, 4]])
    assert out["range_image"][2, 0, 7] == 0 and out["range_image"][2, 0, 6] != 0
    assert torch.equal(out["range_labels"], sample["range_labels"].flip(-1))
    assert out["proj_x"].tolist() == [7, 0, 4]
    assert torch.equal(out["camera_image"], sample["camera_image"].flip(-1))
    flipped_map = mapping.flip(-1)
    assert torch.equal(out["mapping"][0], -flipped_map[0] * flipped_map[2])
    assert torch.equal(out["mapping"][1:], flipped_map[1:])
    assert torch.equal(sample["range_image"], rv) and sample["mapping"] is mapping  # the input is left alone
    by_x = flip_fusion_sample(sample, Crop(0, 2, 3, 4), 8, means, stds, forward="-y")
    assert torch.equal(by_x["range_image"][1], torch.where(filled, -mirrored[1] - 2 * 2.0 / 1.0, mirrored[1]))


def test_random_range_crop_stays_inside_and_takes_the_whole_axis_when_larger() -> None:
    rng = np.random.default_rng(1)
    seen = set()
    for _ in range(200):
        crop = random_range_crop(8, 32, (4, 10), rng)
        assert (crop.height, crop.width) == (4, 10) and crop.fits((8, 32))
        seen.add((crop.top, crop.left))
    assert {t for t, _ in seen} == set(range(5)) and {l for _, l in seen} == set(range(23))
    assert random_range_crop(8, 32, (20, 40), rng) == Crop(0, 0, 8, 32)


def test_fit_camera_cuts_and_pads_at_the_bottom_right() -> None:
    image = np.full((4, 6, 3), 9, dtype=np.uint8)
    labels = np.full((4, 6), 3)
    cut, cut_labels = fit_camera(image, labels, (3, 5))
    assert cut.shape == (3, 5, 3) and cut_labels.shape == (3, 5)
    padded, padded_labels = fit_camera(image, labels, (5, 8))
    assert padded.shape == (5, 8, 3)
    assert (padded[:4, :6] == 9).all() and (padded[4] == PAD_COLOUR).all() and (padded[:, 6:] == PAD_COLOUR).all()
    assert (padded_labels[:4, :6] == 3).all() and (padded_labels[4] == 0).all() and (padded_labels[:, 6:] == 0).all()
    assert fit_camera(image, None, (5, 8))[1] is None


def test_the_camera_size_check_allows_two_percent_per_axis() -> None:
    check_camera_size((98, 980), (100, 1000), "img.png")  # exactly 2 % smaller: padded
    check_camera_size((120, 1200), (100, 1000), "img.png")  # larger: cut
    for shape in ((97, 1000), (100, 979)):
        with pytest.raises(DataError, match=rf"img.png: camera image is {shape[0]}x{shape[1]} \(HxW\), smaller than"):
            check_camera_size(shape, (100, 1000), "img.png")


def test_camera_pretraining_augmentations_keep_image_and_labels_together() -> None:
    rng = np.random.default_rng(0)
    image = np.zeros((20, 30, 3), dtype=np.uint8)
    image[:, :10] = 200  # a bright left third, labelled 5
    labels = np.ones((20, 30), dtype=np.int64)
    labels[:, :10] = 5
    flipped, flipped_labels = augment_camera(image, labels, rng, flip=1.0)
    assert (flipped[:, -10:] == 200).all() and (flipped_labels[:, -10:] == 5).all() and (flipped_labels[:, :20] == 1).all()
    same, same_labels = augment_camera(image, labels, rng, flip=0.0)
    assert np.array_equal(same, image) and np.array_equal(same_labels, labels)
    rotated, rotated_labels = augment_camera(image, labels, np.random.default_rng(3), rotation_deg=30.0)
    assert rotated.shape == image.shape and set(np.unique(rotated_labels)) <= {0, 1, 5}  # nearest: no new ids
    for corner in ((0, 0), (0, -1), (-1, 0), (-1, -1)):  # rotated-in corners: ignore, and the padding colour
        assert rotated_labels[corner] == 0 and tuple(rotated[corner]) == PAD_COLOUR, corner
    cropped, cropped_labels = augment_camera(image, labels, rng, crop=(8, 12))
    assert cropped.shape == (8, 12, 3) and cropped_labels.shape == (8, 12)
    bright = cropped_labels == 5
    assert (cropped[bright] == 200).all() and (cropped[~bright] == 0).all()
    blurred, _ = augment_camera(image, labels, rng, blur=1.0)
    assert 0 < blurred[:, 10:11].mean() < 200  # the edge is smoothed


def test_normalise_camera_uses_the_imagenet_statistics() -> None:
    image = np.zeros((1, 2, 3), dtype=np.uint8)
    image[0, 1] = (255, 128, 0)
    chw = normalise_camera(image)
    assert chw.shape == (3, 1, 2) and chw.dtype == torch.float32
    for c in range(3):
        assert chw[c, 0, 0].item() == pytest.approx(-IMAGENET_MEAN[c] / IMAGENET_STD[c], rel=1e-6)
        value = (255, 128, 0)[c] / 255.0
        assert chw[c, 0, 1].item() == pytest.approx((value - IMAGENET_MEAN[c]) / IMAGENET_STD[c], rel=1e-5)


def test_augment_options_defaults_and_typos() -> None:
    assert augment_options(None) == {"flip": 0.0, "crop": None, "blur": 0.0, "rotation_deg": 0.0}
    assert augment_options({"flip": 0.5, "crop": (2, 3)})["crop"] == (2, 3)
    with pytest.raises(ValueError, match="unknown augmentation 'flips'"):
        augment_options({"flips": 1.0})


class Scripted:
    """A random generator that answers from a script and records what it was asked."""

    def __init__(self, random=(), uniform=(), integers=()) -> None:
        self.answers = {"random": list(random), "uniform": list(uniform), "integers": list(integers)}
        self.asked: list[tuple] = []

    def _answer(self, kind: str, *args):
        self.asked.append((kind, *args))
        return self.answers[kind].pop(0)

    def random(self):
        return self._answer("random")

    def uniform(self, low, high):
        return self._answer("uniform", low, high)

    def integers(self, low, high=None):
        return self._answer("integers", low, high)


def _scene(h: int = 6, w: int = 8):
    image = np.arange(h * w * 3, dtype=np.uint8).reshape(h, w, 3)
    labels = (np.arange(h * w).reshape(h, w) % 19 + 1).astype(np.int64)
    return image, labels


def test_each_camera_augmentation_draws_only_when_asked_and_at_its_probability() -> None:
    image, labels = _scene()
    rng = Scripted()
    out_image, out_labels = augment_camera(image, labels, rng)
    assert rng.asked == [] and np.array_equal(out_image, image) and np.array_equal(out_labels, labels)
    rng = Scripted(random=[0.5, 0.25])
    out_image, out_labels = augment_camera(image, labels, rng, flip=0.5, blur=0.25)  # a draw equal to p: no
    assert rng.asked == [("random",), ("random",)] and np.array_equal(out_image, image)
    rng = Scripted(random=[0.49])
    out_image, out_labels = augment_camera(image, labels, rng, flip=0.5)
    assert np.array_equal(out_image, image[:, ::-1]) and np.array_equal(out_labels, labels[:, ::-1])


def test_rotation_turns_about_the_image_centre_and_fills_with_the_pad_colour_and_ignore() -> None:
    image, labels = _scene()
    rng = Scripted(uniform=[180.0])
    out_image, out_labels = augment_camera(image, labels, rng, rotation_deg=5.0)
    assert rng.asked == [("uniform", -5.0, 5.0)]
    h, w = labels.shape  # about (w/2, h/2): output pixel (i, j) reads input (h - i, w - j)
    assert np.array_equal(out_labels[1:, 1:], labels[h - 1:0:-1, w - 1:0:-1]) and out_labels.dtype == np.int64
    assert np.array_equal(out_image[1:, 1:], image[h - 1:0:-1, w - 1:0:-1])
    assert (out_labels[0] == 0).all() and (out_labels[:, 0] == 0).all()
    assert (out_image[0] == PAD_COLOUR).all() and (out_image[:, 0] == PAD_COLOUR).all()


def test_blur_draws_its_sigma_from_half_to_two_pixels() -> None:
    import cv2

    image, labels = _scene()
    rng = Scripted(random=[0.0], uniform=[1.5])
    out_image, out_labels = augment_camera(image, labels, rng, blur=0.5)
    assert rng.asked == [("random",), ("uniform", 0.5, 2.0)]
    assert np.array_equal(out_image, cv2.GaussianBlur(image, (0, 0), sigmaX=1.5))  # both kernel sides from sigma
    assert not np.array_equal(out_image, cv2.GaussianBlur(image, (0, 1), sigmaX=1.5))
    assert np.array_equal(out_labels, labels)


def test_the_camera_crop_draws_its_corner_in_range_and_pads_a_small_image() -> None:
    image, labels = _scene(6, 8)
    rng = Scripted(integers=[1, 2])
    out_image, out_labels = augment_camera(image, labels, rng, crop=(4, 5))
    assert rng.asked == [("integers", 0, 3), ("integers", 0, 4)]  # top in [0, 6 - 4], left in [0, 8 - 5]
    assert np.array_equal(out_labels, labels[1:5, 2:7]) and np.array_equal(out_image, image[1:5, 2:7])
    rng = Scripted(integers=[0, 0])
    out_image, out_labels = augment_camera(image, labels, rng, crop=(8, 10))
    assert rng.asked == [("integers", 0, 1), ("integers", 0, 1)]  # larger than the image: the corner only
    assert out_labels.shape == (8, 10) and (out_labels[6:] == 0).all() and (out_image[:, 8:] == PAD_COLOUR).all()


def test_the_range_crop_draws_its_corner_from_zero() -> None:
    rng = Scripted(integers=[2, 5])
    assert random_range_crop(8, 32, (4, 16), rng) == Crop(2, 5, 4, 16)
    assert rng.asked == [("integers", 0, 5), ("integers", 0, 17)]


@pytest.mark.parametrize("size", [(6, 10), (8, 8)])
def test_fit_camera_pads_one_axis_alone(size) -> None:
    image, labels = _scene(6, 8)
    out_image, out_labels = fit_camera(image, labels, size)
    assert out_image.shape == (*size, 3) and out_labels.shape == size
    assert np.array_equal(out_labels[:6, :8], labels) and np.array_equal(out_image[:6, :8], image)
    assert (out_labels[6:] == 0).all() and (out_labels[:, 8:] == 0).all()
    assert (out_image[6:] == PAD_COLOUR).all() and (out_image[:, 8:] == PAD_COLOUR).all()


def test_the_camera_size_refusal_names_the_sizes_and_the_fix() -> None:
    with pytest.raises(DataError) as refused:
        check_camera_size((90, 300), (96, 320), "scan.png")
    assert str(refused.value) == ("scan.png: camera image is 90x300 (HxW), smaller than the recipe's "
                                  "data.camera_image 96x320 by more than 2%; set data.camera_image to the images' "
                                  "size or regenerate the data")


def test_flipped_pixels_are_floats_and_a_flipped_projection_keeps_integer_columns() -> None:
    flipped = flip_pixels(np.array([[1, 2], [3, 4]]), 10)
    assert flipped.dtype == np.float64 and flipped.tolist() == [[9.0, 2.0], [7.0, 4.0]]
    assert flip_projection(_projection()).proj_x.dtype == np.int64


def test_a_built_sample_flip_counts_a_faint_pixel_as_filled_and_flips_the_camera_labels() -> None:
    crop = Crop(0, 1, 2, 2)
    sample = {"range_image": torch.zeros(5, 2, 4), "range_labels": torch.zeros(2, 4, dtype=torch.long),
              "camera_labels": torch.arange(6).reshape(2, 3)}
    sample["range_image"][2, 0, 0] = 0.5  # a point whose channels sum to less than 1
    out = flip_fusion_sample(sample, crop, 4, [0.0] * 5, [1.0] * 5)
    assert out["range_image"][2, 0, 3] == -0.5
    assert torch.equal(out["camera_labels"], sample["camera_labels"].flip(-1))
