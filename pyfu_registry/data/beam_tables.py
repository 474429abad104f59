"""Lidar beam tables: each laser's elevation and horizontal offset, for per-beam range-view rows
and for the synthetic lidar that fires at them.

Shipped: ``pandar64`` (``resources/pandar64_beams.csv``, from the PandaSet development kit; its
header names the source). A table of ``L`` lasers serves a range view of ``L`` rows, or of
``L / k`` rows for a whole ``k`` (every ``k``-th laser from the top: a thinned lidar, as the
CPU demo's 32-beam Pandar64).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

BEAM_TABLES: tuple[str, ...] = ("pandar64",)


@dataclass(frozen=True, eq=False)
class BeamTable:
    """Lasers in channel order: elevation and horizontal angle offset (degrees)."""

    name: str
    elevation_deg: np.ndarray
    azimuth_offset_deg: np.ndarray

    def __len__(self) -> int:
        return int(self.elevation_deg.shape[0])

    def thinned(self, beams: int) -> "BeamTable":
        """Every ``len / beams``-th laser from the top laser on (the table itself for ``beams == len``)."""
        if beams < 2 or len(self) % beams:
            raise ValueError(f"beam table {self.name} has {len(self)} lasers: {beams} beams must divide it "
                             f"(and be at least 2)")
        order = np.argsort(-self.elevation_deg, kind="stable")[:: len(self) // beams]
        return BeamTable(f"{self.name}/{beams}", self.elevation_deg[order], self.azimuth_offset_deg[order])

    def row_elevations_deg(self, beams: int | None = None) -> tuple[float, ...]:
        """Elevations of the range-view rows, top row first (one row per laser of the thinned table)."""
        table = self.thinned(beams or len(self))
        return tuple(float(v) for v in np.sort(table.elevation_deg)[::-1])


@lru_cache(maxsize=None)
def load_beam_table(name: str) -> BeamTable:
    """A shipped beam table by name (``BEAM_TABLES``)."""
    if name not in BEAM_TABLES:
        raise ValueError(f"unknown beam table {name!r}; shipped: {', '.join(BEAM_TABLES)}")
    text = (resources.files("pyfu_registry.data") / "resources" / f"{name}_beams.csv").read_text()
    rows = list(csv.DictReader(line for line in text.splitlines() if line and not line.startswith("#")))
    elevation = np.array([float(r["vertical_angle"]) for r in rows])
    offset = np.array([float(r["horizontal_angle_offset"]) for r in rows])
    return BeamTable(name, elevation, offset)
