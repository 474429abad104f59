"""Tiny data sets for the data tests (imported by the test modules, not a conftest)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pyfu_registry.data.config import DataConfig
from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, write_dataset

TINY_BEAMS, TINY_COLUMNS, TINY_IMAGE = 16, 128, (48, 160)


def tiny_synth_config(seed: int = 0, scans: int = 3, sequences=("00", "08")) -> SynthConfig:
    return SynthConfig(sequences=tuple(sequences), scans=scans, seed=seed,
                       scanner=ScannerConfig(beams=TINY_BEAMS, columns=TINY_COLUMNS), image_hw=TINY_IMAGE)


def write_tiny(root: Path, **kwargs) -> Path:
    write_dataset(root, tiny_synth_config(**kwargs))
    return root


def tiny_data_config(root: Path, **overrides) -> DataConfig:
    """Data config of the tiny synthetic set; the overlap crop (from `pyfu data overlap --centred`) is
    centred: 2 * 50 + 28 = 128."""
    base = {
        "dataset": "synthetic", "root": str(root),
        "range_image": {"height": TINY_BEAMS, "width": TINY_COLUMNS, "fov_up_deg": 2.0, "fov_down_deg": -24.8},
        "camera_image": {"height": TINY_IMAGE[0], "width": TINY_IMAGE[1]},
        "overlap": {"top": 0, "left": 50, "height": 10, "width": 28},
        "train_sequences": ["00"], "valid_sequences": ["08"],
    }
    base.update(overrides)
    return DataConfig.model_validate(base)


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory) -> Path:
    """A tiny synthetic data set (sequences 00 and 08, 3 scans each), written once per session."""
    return write_tiny(tmp_path_factory.mktemp("tiny_synth"))
