"""Procedural street scenes made of planes, boxes, vertical cylinders and spheres.

World frame: x along the street (the ego vehicle drives towards +x), y to the left, z up,
ground at z = 0, metres. Every primitive carries a *material*: the raw SemanticKITTI label id,
the lidar remission it returns and how the camera paints it.

Fusion matters by construction: some materials share geometry *and* remission and differ only
in colour, so a lidar-only model cannot separate them while a camera can:

* road (40) and parking (44): the same ground plane, the same asphalt remission; parking is
  painted blue-grey with white bay lines;
* sidewalk (48) and other-ground (49): the same raised 15 cm slabs, the same paving remission;
  sidewalk is light grey, other-ground brick red;
* car (10) and other-vehicle (20): the same two-box bodies drawn from the same size
  distribution, the same paint remission; cars take ordinary paint colours, other vehicles
  yellow or orange only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Ground zones (|y| in metres): road, parking lane / shoulder, sidewalk, then terrain.
ROAD_HALF_WIDTH = 4.0
PARKING_OUTER = 6.5
SIDEWALK_OUTER = 9.5
KERB_HEIGHT = 0.15


@dataclass(frozen=True)
class Material:
    """How a surface answers each sensor: its raw label, lidar remission and camera texture."""

    label: int
    remission: float
    texture: str = "noise"


#: Materials by name. Pairs marked "twin" share remission (and geometry) and differ in colour.
MATERIALS: dict[str, Material] = {
    "road": Material(40, 0.18, "road"),           # twin of parking
    "parking": Material(44, 0.18, "parking"),     # twin of road
    "sidewalk": Material(48, 0.32, "paving"),     # twin of other-ground
    "other-ground": Material(49, 0.32, "paving"),  # twin of sidewalk
    "terrain": Material(72, 0.42, "noise"),
    "building": Material(50, 0.26, "facade"),
    "fence": Material(51, 0.36, "stripes"),
    "vegetation": Material(70, 0.50, "leaves"),
    "trunk": Material(71, 0.30, "noise"),
    "pole": Material(80, 0.40, "plain"),
    "traffic-sign": Material(81, 0.85, "plain"),
    "car": Material(10, 0.22, "paint"),           # twin of other-vehicle
    "other-vehicle": Material(20, 0.22, "paint"),  # twin of car
    "truck": Material(18, 0.25, "paint"),
    "person": Material(30, 0.14, "noise"),
    "bicycle": Material(11, 0.30, "plain"),
    "bicyclist": Material(31, 0.16, "noise"),
    "motorcycle": Material(15, 0.28, "paint"),
}
MATERIAL_NAMES: tuple[str, ...] = tuple(MATERIALS)
MATERIAL_INDEX: dict[str, int] = {name: i for i, name in enumerate(MATERIAL_NAMES)}
#: Per material index: raw label id and remission (arrays for vectorised lookup).
MATERIAL_LABELS = np.array([m.label for m in MATERIALS.values()], dtype=np.uint32)
MATERIAL_REMISSION = np.array([m.remission for m in MATERIALS.values()], dtype=np.float32)

#: Camera colours (RGB) per material; vehicles pick per instance from their palette.
BASE_COLOURS: dict[str, tuple[int, int, int]] = {
    "road": (72, 72, 76), "parking": (70, 96, 140), "sidewalk": (178, 176, 168),
    "other-ground": (150, 70, 52), "terrain": (110, 140, 60), "fence": (150, 120, 90),
    "vegetation": (50, 120, 40), "trunk": (90, 60, 35), "pole": (130, 130, 135),
    "traffic-sign": (40, 80, 200), "truck": (200, 200, 205), "person": (60, 50, 110),
    "bicycle": (30, 30, 30), "bicyclist": (160, 40, 40), "motorcycle": (40, 40, 45),
}
CAR_PALETTE = ((170, 30, 30), (30, 50, 150), (175, 175, 180), (35, 35, 38), (225, 225, 225), (40, 90, 60))
OTHER_VEHICLE_PALETTE = ((235, 195, 30), (235, 125, 20))
BUILDING_PALETTE = ((200, 180, 150), (150, 150, 155), (160, 90, 70), (215, 210, 195))


@dataclass
class PrimitiveSet:
    """Primitives of one kind as parallel arrays (``P`` rows)."""

    params: np.ndarray          # P x k geometry parameters (meaning depends on the kind)
    material: np.ndarray        # P int material index
    colour: np.ndarray          # P x 3 float RGB in [0, 1]

    @classmethod
    def empty(cls, k: int) -> "PrimitiveSet":
        return cls(np.zeros((0, k)), np.zeros(0, dtype=np.int64), np.zeros((0, 3)))

    def __len__(self) -> int:
        return int(self.params.shape[0])


@dataclass
class Scene:
    """A street: the ground (zones by |y|, parking / other-ground segments along x) and primitives.

    Boxes: ``cx, cy, cz, hx, hy, hz, yaw``; cylinders (vertical): ``cx, cy, z0, z1, radius``;
    spheres: ``cx, cy, cz, radius``. ``parking`` lists ``(x0, x1, side)`` segments of the
    parking lane (side +1 left, -1 right); elsewhere the lane is road.
    """

    length: float
    boxes: PrimitiveSet
    cylinders: PrimitiveSet
    spheres: PrimitiveSet
    parking: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def ground_material(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Material index of the ground plane at world ``(x, y)``."""
        ay = np.abs(y)
        out = np.full(x.shape, MATERIAL_INDEX["terrain"], dtype=np.int64)
        out[ay < PARKING_OUTER] = MATERIAL_INDEX["road"]
        lane = (ay >= ROAD_HALF_WIDTH) & (ay < PARKING_OUTER)
        for x0, x1, side in self.parking:
            inside = lane & (x >= x0) & (x < x1) & (np.sign(y) == side)
            out[inside] = MATERIAL_INDEX["parking"]
        return out


class _Builder:
    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.boxes: list[tuple] = []
        self.cylinders: list[tuple] = []
        self.spheres: list[tuple] = []

    def colour(self, name: str, palette: tuple | None = None) -> np.ndarray:
        base = palette[self.rng.integers(len(palette))] if palette else BASE_COLOURS[name]
        jitter = self.rng.uniform(-12, 12, size=3)
        return np.clip((np.asarray(base, dtype=float) + jitter) / 255.0, 0.0, 1.0)

    def box(self, name, centre, half, yaw=0.0, palette=None, colour=None) -> None:
        colour = self.colour(name, palette) if colour is None else colour
        self.boxes.append((*centre, *half, yaw, MATERIAL_INDEX[name], colour))

    def cylinder(self, name, x, y, z0, z1, radius, palette=None) -> None:
        self.cylinders.append((x, y, z0, z1, radius, MATERIAL_INDEX[name], self.colour(name, palette)))

    def sphere(self, name, centre, radius) -> None:
        self.spheres.append((*centre, radius, MATERIAL_INDEX[name], self.colour(name)))

    @staticmethod
    def _pack(rows: list[tuple], k: int) -> PrimitiveSet:
        if not rows:
            return PrimitiveSet.empty(k)
        params = np.array([r[:k] for r in rows], dtype=np.float64)
        material = np.array([r[k] for r in rows], dtype=np.int64)
        colour = np.array([r[k + 1] for r in rows], dtype=np.float64)
        return PrimitiveSet(params, material, colour)

    def build(self, length: float, parking: np.ndarray) -> Scene:
        return Scene(length, self._pack(self.boxes, 7), self._pack(self.cylinders, 5),
                     self._pack(self.spheres, 4), parking)


def _vehicle(b: _Builder, name: str, x: float, y: float, yaw: float, palette) -> None:
    """A two-box vehicle (body + cabin), the same shape model for cars and other vehicles."""
    rng = b.rng
    length, width = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.95)
    body_h, cabin_h = rng.uniform(0.75, 0.95), rng.uniform(0.5, 0.65)
    colour = b.colour(name, palette)
    c, s = np.cos(yaw), np.sin(yaw)
    b.box(name, (x, y, 0.25 + body_h / 2), (length / 2, width / 2, body_h / 2), yaw, colour=colour)
    shift = rng.uniform(-0.4, 0.1)
    cabin_len = length * rng.uniform(0.45, 0.6)
    b.box(name, (x + shift * c, y + shift * s, 0.25 + body_h + cabin_h / 2),
          (cabin_len / 2, width / 2 - 0.08, cabin_h / 2), yaw, colour=colour * 0.8)
    # The gap under the body reads as wheels: four short boxes, the same for both classes.
    for fx in (-0.33, 0.33):
        for fy in (-0.45, 0.45):
            wx, wy = x + fx * length * c - fy * width * s, y + fx * length * s + fy * width * c
            b.box(name, (wx, wy, 0.16), (0.3, 0.12, 0.16), yaw, colour=np.array([0.08, 0.08, 0.08]))


def generate_street(rng: np.random.Generator, length: float = 200.0) -> Scene:
    """A random straight street of ``length`` metres along +x, starting 40 m behind x = 0.

    The ego vehicle is expected to drive the right lane (y = -2), which is kept free of traffic.
    """
    b = _Builder(rng)
    x_start, x_end = -40.0, length
    parking = []
    for side in (1.0, -1.0):
        x = x_start
        # Alternate road shoulder and parking segments; kerb slabs alternate sidewalk / other-ground.
        while x < x_end:
            seg = rng.uniform(12.0, 30.0)
            is_parking = rng.random() < 0.55
            if is_parking:
                parking.append((x, x + seg, side))
            # Vehicles stand along the kerb in parking bays and on the road shoulder alike, so
            # their presence does not give the painted parking bays away to the lidar.
            occupancy = 0.6 if is_parking else 0.45
            px = x + rng.uniform(1.0, 4.0)
            while px < x + seg - 3.0:
                if rng.random() < occupancy:
                    name = "other-vehicle" if rng.random() < 0.4 else "car"
                    palette = OTHER_VEHICLE_PALETTE if name == "other-vehicle" else CAR_PALETTE
                    _vehicle(b, name, px + 2.2, side * 5.25, rng.uniform(-0.05, 0.05), palette)
                px += rng.uniform(5.5, 8.0)
            x += seg
        x = x_start
        while x < x_end:
            seg = rng.uniform(8.0, 25.0)
            name = "other-ground" if rng.random() < 0.35 else "sidewalk"
            b.box(name, (x + seg / 2, side * (PARKING_OUTER + SIDEWALK_OUTER) / 2, KERB_HEIGHT / 2),
                  (seg / 2, (SIDEWALK_OUTER - PARKING_OUTER) / 2, KERB_HEIGHT / 2))
            x += seg
        # Street furniture on the sidewalk edge: poles, some with signs.
        x = x_start + rng.uniform(0, 10)
        while x < x_end:
            py = side * (PARKING_OUTER + 0.4)
            height = rng.uniform(4.0, 7.0)
            b.cylinder("pole", x, py, 0.0, height, rng.uniform(0.07, 0.12))
            if rng.random() < 0.5:
                b.box("traffic-sign", (x, py, rng.uniform(2.0, 2.8)), (0.03, 0.35, 0.35), rng.uniform(-0.2, 0.2))
            x += rng.uniform(12.0, 30.0)
        # Pedestrians and parked bicycles on the sidewalk.
        for _ in range(int(rng.poisson(length / 25))):
            px, py = rng.uniform(x_start, x_end), side * rng.uniform(PARKING_OUTER + 0.8, SIDEWALK_OUTER - 0.4)
            if rng.random() < 0.6:
                b.cylinder("person", px, py, KERB_HEIGHT, KERB_HEIGHT + rng.uniform(1.55, 1.9), rng.uniform(0.2, 0.28))
            else:
                b.box("bicycle", (px, py, KERB_HEIGHT + 0.5), (0.85, 0.05, 0.5), rng.uniform(-0.3, 0.3))
        # Roadside: buildings (with gaps), fences and vegetation on the terrain in the gaps.
        x = x_start
        while x < x_end:
            seg = rng.uniform(10.0, 30.0)
            if rng.random() < 0.6:
                depth, height = rng.uniform(8.0, 15.0), rng.uniform(6.0, 18.0)
                setback = rng.uniform(11.0, 16.0)
                b.box("building", (x + seg / 2, side * (setback + depth / 2), height / 2),
                      (seg / 2 - 0.5, depth / 2, height / 2), palette=BUILDING_PALETTE)
            else:
                if rng.random() < 0.7:
                    b.box("fence", (x + seg / 2, side * (SIDEWALK_OUTER + 0.3), 0.75), (seg / 2, 0.04, 0.75))
                tx = x + rng.uniform(1.0, 5.0)
                while tx < x + seg - 1.0:
                    ty = side * rng.uniform(SIDEWALK_OUTER + 1.2, 16.0)
                    if rng.random() < 0.6:
                        crown_z, radius = rng.uniform(3.0, 5.0), rng.uniform(1.3, 2.6)
                        b.cylinder("trunk", tx, ty, 0.0, crown_z, rng.uniform(0.12, 0.28))
                        b.sphere("vegetation", (tx, ty, crown_z + radius * 0.6), radius)
                    else:
                        b.sphere("vegetation", (tx, ty, rng.uniform(0.0, 0.4)), rng.uniform(0.6, 1.3))
                    tx += rng.uniform(3.0, 7.0)
            x += seg
    # Traffic on the road: cars, other vehicles, trucks, two-wheelers.
    for _ in range(int(rng.poisson(length / 18))):
        px = rng.uniform(x_start + 10, x_end)
        # Oncoming lane only: the ego vehicle drives the right lane (y = -2) through the scene.
        lane = 2.0 + rng.uniform(-0.4, 0.4)
        kind = rng.random()
        yaw = np.pi + rng.uniform(-0.05, 0.05)
        if kind < 0.45:
            _vehicle(b, "car", px, lane, yaw, CAR_PALETTE)
        elif kind < 0.7:
            _vehicle(b, "other-vehicle", px, lane, yaw, OTHER_VEHICLE_PALETTE)
        elif kind < 0.82:
            length_t, height_t = rng.uniform(6.5, 9.0), rng.uniform(2.8, 3.6)
            b.box("truck", (px, lane, 0.3 + height_t / 2), (length_t / 2, 1.25, height_t / 2), yaw)
        elif kind < 0.92:
            b.box("bicyclist", (px, rng.choice([-3.4, 3.4]), 0.85), (0.85, 0.25, 0.85), yaw)
        else:
            b.box("motorcycle", (px, lane, 0.6), (1.0, 0.35, 0.6), yaw)
    parking_arr = np.array(parking, dtype=np.float64).reshape(-1, 3)
    return b.build(length, parking_arr)
