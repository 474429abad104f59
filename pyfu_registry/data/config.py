"""The ``data`` section of a recipe: which data set, where, and the input geometry."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from ..recipe.section import Section
from ..specs import Crop


class RangeImageConfig(Section):
    """Spherical projection of the scan (RangeNet++ convention) and its input normalisation.

    Defaults are the HDL-64E of SemanticKITTI; Pandar64 (PandaSet): ``height 64, width 1800,
    fov_up_deg 15, fov_down_deg -25``. ``means`` / ``stds`` (range, x, y, z, remission) override
    the data set's normalisation: otherwise ``ROOT/stats.json`` when present (written by
    ``pyfu data synth``), else the RangeNet++ SemanticKITTI constants. ``beam_table`` (a shipped
    table, ``pandar64``) maps each point to the row of its nearest laser elevation instead of the
    uniform RangeNet++ pitch (rows then follow the table; the fov only bounds the uniform pitch);
    ``height`` must be the table's lasers or a whole fraction of them. ``forward_axis``: the sensor
    axis at yaw 0 (the centre column), default the data set's own (PandaSet ``-y``, the others
    ``+x``; docs/pandaset.md, "Range-view convention").
    """

    height: int = Field(64, ge=1)
    width: int = Field(2048, ge=1)
    fov_up_deg: float = 3.0
    fov_down_deg: float = -25.0
    means: tuple[float, float, float, float, float] | None = None
    stds: tuple[float, float, float, float, float] | None = None
    beam_table: Literal["pandar64"] | None = None
    forward_axis: Literal["+x", "-x", "+y", "-y"] | None = None

    def row_elevations_deg(self) -> tuple[float, ...] | None:
        """Per-row beam elevations (top first) for ``beam_table``, None for the uniform pitch."""
        if self.beam_table is None:
            return None
        from .beam_tables import load_beam_table

        return load_beam_table(self.beam_table).row_elevations_deg(self.height)

    @model_validator(mode="after")
    def _check(self) -> "RangeImageConfig":
        if self.fov_up_deg <= self.fov_down_deg:
            raise ValueError("fov_up_deg must be above fov_down_deg")
        if self.beam_table is not None:
            self.row_elevations_deg()  # a height the table cannot fill raises here
        if (self.means is None) != (self.stds is None):
            raise ValueError("give both means and stds, or neither")
        if self.means is not None and not all(math.isfinite(v) for v in (*self.means, *self.stds)):
            raise ValueError("means and stds must be finite numbers")
        if self.stds is not None and min(self.stds) <= 0:
            raise ValueError("stds must be positive")
        return self


class CameraImageConfig(Section):
    """Size the camera image is brought to (pad or crop) before it reaches the model."""

    height: int = Field(376, ge=1)
    width: int = Field(1241, ge=1)


class OverlapConfig(Section):
    """Overlap field of view as a window of the range image (range-view pixels).

    The default is SemanticKITTI's 45 x 485 window around the forward direction (column
    ``W / 2`` of a 2048-wide range view); ``pyfu data overlap`` derives it for a data set.
    """

    top: int = Field(0, ge=0)
    left: int = Field(781, ge=0)
    height: int = Field(45, ge=1)
    width: int = Field(485, ge=1)

    def crop(self) -> Crop:
        return Crop(self.top, self.left, self.height, self.width)


class DataConfig(Section):
    """Data set and input geometry; ``root`` is relative to the working directory.

    ``camera_root`` is a KITTI semantic segmentation benchmark folder for camera pretraining
    (the synthetic set brings its own camera labels). ``label_config`` names a shipped label
    configuration or a YAML path (default: the data set's own). ``camera_name`` picks the
    PandaSet camera.
    """

    dataset: Literal["synthetic", "semantic_kitti", "pandaset"] = "synthetic"
    root: str = "data/synthetic"
    camera_root: str | None = None
    range_image: RangeImageConfig = RangeImageConfig()
    camera_image: CameraImageConfig = CameraImageConfig()
    overlap: OverlapConfig = OverlapConfig()
    train_sequences: list[str] = ["00"]
    valid_sequences: list[str] = ["08"]
    num_workers: int = Field(0, ge=0)
    skip_bad_samples: bool = False
    label_config: str | None = None
    camera_name: str = "front_camera"


#: Sensor axis at yaw 0 of each data set's range view (PandaSet: pandaset_geometry.PANDASET_FORWARD_AXIS).
DATASET_FORWARD_AXIS: dict[str, str] = {"synthetic": "+x", "semantic_kitti": "+x", "pandaset": "-y"}


def range_view_geometry(config: DataConfig) -> dict:
    """``forward`` and ``row_elevations_deg`` of :func:`~..geometry.spherical.spherical_projection` for a data section."""
    ri = config.range_image
    return {"forward": ri.forward_axis or DATASET_FORWARD_AXIS[config.dataset],
            "row_elevations_deg": ri.row_elevations_deg()}


#: Training classes (ignore class 0 included) of each data set, for the class-count check.
DATASET_NUM_CLASSES: dict[str, int] = {"synthetic": 20, "semantic_kitti": 20, "pandaset": 15}
