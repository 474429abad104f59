"""The ``data`` section of a recipe: which data set, where, and the input geometry."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from ..specs import Crop


class Section(BaseModel):
    """Base of recipe sections: unknown keys are an error."""

    model_config = ConfigDict(extra="forbid")


class RangeImageConfig(Section):
    """Spherical projection of the scan (RangeNet++ convention)."""

    height: int = Field(64, ge=1)
    width: int = Field(2048, ge=1)
    fov_up_deg: float = 3.0
    fov_down_deg: float = -25.0


class CameraImageConfig(Section):
    """Size the camera image is brought to (pad or crop) before it reaches the model."""

    height: int = Field(376, ge=1)
    width: int = Field(1241, ge=1)


class OverlapConfig(Section):
    """Overlap field of view as a window of the range image (range-view pixels)."""

    top: int = Field(0, ge=0)
    left: int = Field(0, ge=0)
    height: int = Field(45, ge=1)
    width: int = Field(485, ge=1)

    def crop(self) -> Crop:
        return Crop(self.top, self.left, self.height, self.width)


class DataConfig(Section):
    """Data set and input geometry; ``root`` is relative to the working directory."""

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


#: Training classes (ignore class 0 included) of each data set, for the class-count check.
DATASET_NUM_CLASSES: dict[str, int] = {"synthetic": 20, "semantic_kitti": 20, "pandaset": 15}
