"""Vectorised ray casting from one origin against a :class:`~.scene.Scene` (numpy, rays × primitives)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import BASE_COLOURS, MATERIAL_INDEX, PrimitiveSet, Scene

_EPS = 1e-3
#: Rays per chunk are chosen so that a chunk's rays × primitives matrices stay near this size.
_CHUNK_ELEMENTS = 1 << 21
_RAYS_PER_SECTOR = 1024

#: Ground colour (RGB in [0, 1]) per material index, for the ground plane's zones.
_GROUND_COLOURS = np.zeros((len(MATERIAL_INDEX), 3))
for _name in ("road", "parking", "terrain"):
    _GROUND_COLOURS[MATERIAL_INDEX[_name]] = np.asarray(BASE_COLOURS[_name]) / 255.0


@dataclass
class Hits:
    """Per ray: distance ``t`` (inf on a miss), material index (-1), RGB colour, unit normal."""

    t: np.ndarray
    material: np.ndarray
    colour: np.ndarray
    normal: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t)


def _cull(prims: PrimitiveSet, centres: np.ndarray, radii: np.ndarray, origin: np.ndarray,
          max_range: float, forward: np.ndarray | None) -> np.ndarray:
    rel = centres - origin
    keep = np.linalg.norm(rel, axis=1) < max_range + radii
    if forward is not None:
        keep &= rel @ forward > -radii
    return np.flatnonzero(keep)


def _boxes_t(o: np.ndarray, d: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distances (C × P) of rays ``d`` from ``o`` to yawed boxes ``p`` (inf on a miss)."""
    cos, sin = np.cos(p[:, 6]), np.sin(p[:, 6])
    rel = o - p[:, :3]
    ox, oy = rel[:, 0] * cos + rel[:, 1] * sin, -rel[:, 0] * sin + rel[:, 1] * cos
    dx = d[:, :1] * cos + d[:, 1:2] * sin
    dy = -d[:, :1] * sin + d[:, 1:2] * cos
    near = np.full(dx.shape, -np.inf)
    far = np.full(dx.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for o_ax, d_ax, h in ((ox, dx, p[:, 3]), (oy, dy, p[:, 4]), (rel[:, 2], np.broadcast_to(d[:, 2:3], dx.shape), p[:, 5])):
            inv = 1.0 / np.where(np.abs(d_ax) < 1e-12, 1e-12, d_ax)
            t1, t2 = (-h - o_ax) * inv, (h - o_ax) * inv
            np.maximum(near, np.minimum(t1, t2), out=near)
            np.minimum(far, np.maximum(t1, t2), out=far)
    return np.where((far >= near) & (near > _EPS), near, np.inf)


def _cylinders_t(o: np.ndarray, d: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distances (C × P) to vertical cylinders ``cx, cy, z0, z1, r`` with their top caps."""
    ox, oy = o[0] - p[:, 0], o[1] - p[:, 1]
    a = (d[:, 0] ** 2 + d[:, 1] ** 2)[:, None]
    b = 2.0 * (d[:, :1] * ox + d[:, 1:2] * oy)
    c = ox ** 2 + oy ** 2 - p[:, 4] ** 2
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2.0 * a)
        z = o[2] + t_side * d[:, 2:3]
        side_ok = (disc >= 0) & (t_side > _EPS) & (z >= p[:, 2]) & (z <= p[:, 3]) & (c > 0)
        t_cap = (p[:, 3] - o[2]) / d[:, 2:3]
        cx, cy = ox + t_cap * d[:, :1], oy + t_cap * d[:, 1:2]
        cap_ok = (t_cap > _EPS) & (cx * cx + cy * cy <= p[:, 4] ** 2) & (o[2] > p[:, 3])
    return np.minimum(np.where(side_ok, t_side, np.inf), np.where(cap_ok, t_cap, np.inf))


def _spheres_t(o: np.ndarray, d: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distances (C × P) to spheres ``cx, cy, cz, r``."""
    oc = o - p[:, :3]
    b = d @ oc.T
    c = (oc ** 2).sum(axis=1) - p[:, 3] ** 2
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    return np.where((disc >= 0) & (t > _EPS) & (c > 0), t, np.inf)


def _box_normals(point: np.ndarray, p: np.ndarray) -> np.ndarray:
    cos, sin = np.cos(p[:, 6]), np.sin(p[:, 6])
    rel = point - p[:, :3]
    local = np.stack([rel[:, 0] * cos + rel[:, 1] * sin, -rel[:, 0] * sin + rel[:, 1] * cos, rel[:, 2]], axis=1)
    scaled = np.abs(local) / p[:, 3:6]
    axis = np.argmax(scaled, axis=1)
    n_local = np.zeros_like(local)
    n_local[np.arange(len(axis)), axis] = np.sign(local[np.arange(len(axis)), axis])
    return np.stack([n_local[:, 0] * cos - n_local[:, 1] * sin, n_local[:, 0] * sin + n_local[:, 1] * cos, n_local[:, 2]], axis=1)


def cast(scene: Scene, origin: np.ndarray, dirs: np.ndarray, *, max_range: float = 120.0,
         forward: np.ndarray | None = None, normals: bool = False) -> Hits:
    """Cast unit rays ``dirs`` (R × 3, world frame) from ``origin``; nearest hit per ray.

    ``forward`` (a unit vector) culls primitives entirely behind the origin (for cameras).
    """
    origin = np.asarray(origin, dtype=np.float64)
    dirs = np.asarray(dirs, dtype=np.float64)
    n = dirs.shape[0]
    kinds = []
    for prims, t_fn, centres, radii in (
        (scene.boxes, _boxes_t, scene.boxes.params[:, :3], np.linalg.norm(scene.boxes.params[:, 3:6], axis=1)),
        (scene.cylinders, _cylinders_t,
         np.c_[scene.cylinders.params[:, :2], scene.cylinders.params[:, 2:4].mean(axis=1)],
         np.hypot(scene.cylinders.params[:, 4], (scene.cylinders.params[:, 3] - scene.cylinders.params[:, 2]) / 2)),
        (scene.spheres, _spheres_t, scene.spheres.params[:, :3], scene.spheres.params[:, 3]),
    ):
        idx = _cull(prims, centres, radii, origin, max_range, forward)
        kinds.append((t_fn, idx, centres[idx], radii[idx]))
    idx_params = [prims.params[k[1]] for prims, k in zip((scene.boxes, scene.cylinders, scene.spheres), kinds)]

    best_t = np.full(n, np.inf)
    best_kind = np.full(n, -1, dtype=np.int64)   # 0 boxes, 1 cylinders, 2 spheres, 3 ground
    best_idx = np.zeros(n, dtype=np.int64)
    # Azimuth sectors: a ray is only tested against primitives whose bounding sphere, seen from
    # the origin, overlaps the ray's sector. This is what keeps rays × primitives small.
    # About a thousand rays per sector (the result does not depend on the sector count).
    sectors = int(np.clip(n // _RAYS_PER_SECTOR, 32, 1024))
    ray_az = np.arctan2(dirs[:, 1], dirs[:, 0])
    sector = np.minimum(((ray_az + np.pi) / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
    order = np.argsort(sector, kind="stable")
    bounds = np.searchsorted(sector[order], np.arange(sectors + 1))
    half_sector = np.pi / sectors
    spans = []
    for _, idx, centres, radii in kinds:
        rel = centres - origin
        dist = np.linalg.norm(rel[:, :2], axis=1)
        half = np.where(dist > radii, np.arcsin(np.clip(radii / np.maximum(dist, 1e-9), 0, 1)), np.pi)
        spans.append((np.arctan2(rel[:, 1], rel[:, 0]), half))
    for k in range(sectors):
        rays = order[bounds[k]:bounds[k + 1]]
        if not len(rays):
            continue
        centre_az = -np.pi + (k + 0.5) * 2 * half_sector
        for kind, ((t_fn, idx, centres, radii), (az, half)) in enumerate(zip(kinds, spans)):
            gap = np.abs(np.angle(np.exp(1j * (az - centre_az))))
            sub = np.flatnonzero(gap <= half + half_sector)
            if not len(sub):
                continue
            params = idx_params[kind][sub]
            chunk = max(64, _CHUNK_ELEMENTS // len(sub))
            for start in range(0, len(rays), chunk):
                sl = rays[start:start + chunk]
                t = t_fn(origin, dirs[sl], params)
                arg = np.argmin(t, axis=1)
                t_min = t[np.arange(len(sl)), arg]
                better = t_min < best_t[sl]
                best_t[sl[better]] = t_min[better]
                best_kind[sl[better]] = kind
                best_idx[sl[better]] = idx[sub[arg[better]]]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dirs[:, 2] < -1e-9, -origin[2] / dirs[:, 2], np.inf)
    ground = t_ground < best_t
    best_t = np.where(ground, t_ground, best_t)
    best_kind[ground] = 3
    best_t[best_t > max_range] = np.inf
    best_kind[~np.isfinite(best_t)] = -1

    material = np.full(n, -1, dtype=np.int64)
    colour = np.zeros((n, 3))
    normal = np.zeros((n, 3))
    point = origin + dirs * np.where(np.isfinite(best_t), best_t, 0.0)[:, None]
    for kind, prims in enumerate((scene.boxes, scene.cylinders, scene.spheres)):
        sel = np.flatnonzero(best_kind == kind)
        if not len(sel):
            continue
        j = best_idx[sel]
        material[sel] = prims.material[j]
        colour[sel] = prims.colour[j]
        if normals:
            p = prims.params[j]
            if kind == 0:
                normal[sel] = _box_normals(point[sel], p)
            elif kind == 1:
                side = np.c_[point[sel, :2] - p[:, :2], np.zeros(len(sel))]
                on_cap = point[sel, 2] >= p[:, 3] - 1e-6
                side[on_cap] = (0.0, 0.0, 1.0)
                normal[sel] = side / np.linalg.norm(side, axis=1, keepdims=True).clip(1e-9)
            else:
                normal[sel] = (point[sel] - p[:, :3]) / p[:, 3:4]
    sel = np.flatnonzero(best_kind == 3)
    material[sel] = scene.ground_material(point[sel, 0], point[sel, 1])
    colour[sel] = _GROUND_COLOURS[material[sel]]
    normal[sel] = (0.0, 0.0, 1.0)
    return Hits(best_t, material, colour, normal)
