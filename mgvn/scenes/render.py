"""A numpy ray caster: the first-person RGB view of a pose (Sec. V: 84×84 views).

Every pixel's ray is intersected with every box of the scene (slab test), the
floor and the ceiling; the nearest hit is shaded with its box's texture,
evaluated in world coordinates (so no two poses see the same pixels) and a
simple face-dependent light. Views are rendered at ``supersample`` times the
output size and averaged down, which anti-aliases edges.

Camera: at the centre of the agent's cell, ``EYE_HEIGHT`` above the floor,
looking along the heading, 90 degrees horizontal and vertical field of view.
"""

from __future__ import annotations

import numpy as np

from .spec import CELL, EYE_HEIGHT, HEADING_VECTORS, WALL_HEIGHT, Box, SceneSpec

VIEW_SIZE = 84  # paper: 300x300 frames downsampled to 84x84
FOV_DEG = 90.0
CONTENT_KINDS = ("furniture", "door", "window", "picture")


def camera_pose(cell: tuple[int, int], heading: int) -> tuple[np.ndarray, np.ndarray]:
    """``(position (3,), forward (3,))`` of the camera at a grid pose."""
    i, j = cell
    pos = np.array([(i + 0.5) * CELL, (j + 0.5) * CELL, EYE_HEIGHT])
    di, dj = HEADING_VECTORS[heading % 4]
    return pos, np.array([di, dj, 0.0])


def _rays(forward: np.ndarray, n: int, fov_deg: float) -> np.ndarray:
    """``(n*n, 3)`` ray directions through pixel centres, row-major from the top-left."""
    right = np.array([forward[1], -forward[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    half = np.tan(np.radians(fov_deg) / 2)
    c = ((np.arange(n) + 0.5) / n * 2 - 1) * half
    px, py = np.meshgrid(c, -c)  # py: +half at the top row
    d = forward[None, :] + px.reshape(-1, 1) * right[None, :] + py.reshape(-1, 1) * up[None, :]
    d[d == 0] = 1e-9
    return d


def _hash(a: np.ndarray, b: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic value noise in [0, 1) on an integer lattice."""
    h = (a.astype(np.int64) * 73856093) ^ (b.astype(np.int64) * 19349663) ^ (int(seed) * 83492791 & 0x7FFFFFFF)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFF).astype(np.float32) / 65536.0


def _noise(u, v, seed, scale):
    return _hash(np.floor(u / scale), np.floor(v / scale), seed)


def shade(pattern: str, color, u: np.ndarray, v: np.ndarray, seed: int, extent=None) -> np.ndarray:
    """``(P, 3)`` RGB in [0, 1] of ``pattern`` at face coordinates ``u, v`` (metres).

    ``extent`` is ``(u0, u1, v0, v1)`` of the face (scalars or per-pixel arrays), used by patterns drawn
    relative to their own frame (doors, windows, pictures, drawers).
    """
    base = np.asarray(color, dtype=np.float32)[None, :]
    fine = _noise(u, v, seed, 0.04)[:, None]
    out = base * (0.95 + 0.08 * fine)  # every surface carries fine, position-unique noise
    if pattern == "plain":
        return out
    if pattern == "stripes":
        return out * (0.86 + 0.14 * (np.floor(u / 0.15) % 2))[:, None]
    if pattern in ("tiles", "floor_tiles"):
        size = 0.25 if pattern == "tiles" else 0.5
        grout = (np.abs((u / size) - np.round(u / size)) < 0.04) | (np.abs((v / size) - np.round(v / size)) < 0.04)
        tile = 0.9 + 0.15 * _noise(u, v, seed + 1, size)
        return np.where(grout[:, None], out * 0.6, out * tile[:, None])
    if pattern == "brick":
        row = np.floor(v / 0.15)
        uu = u + 0.15 * (row % 2)
        mortar = (np.abs(v / 0.15 - np.round(v / 0.15)) < 0.08) | (np.abs(uu / 0.3 - np.round(uu / 0.3)) < 0.04)
        brick = 0.85 + 0.25 * _hash(np.floor(uu / 0.3), row, seed)
        return np.where(mortar[:, None], np.full_like(out, 0.82), out * brick[:, None])
    if pattern == "dots":
        du = (u % 0.2) - 0.1
        dv = (v % 0.2) - 0.1
        dot = du * du + dv * dv < 0.03 ** 2
        return np.where(dot[:, None], out * 0.7, out)
    if pattern == "wood":
        streak = 0.85 + 0.2 * _hash(np.floor(v / 0.08), np.zeros_like(v), seed) + 0.05 * np.sin(u * 40 + v * 7)
        return out * streak[:, None]
    if pattern == "carpet":
        return out * (0.85 + 0.3 * _noise(u, v, seed + 2, 0.02))[:, None]
    if pattern == "fabric":
        return out * (0.88 + 0.2 * _noise(u, v, seed + 3, 0.03))[:, None]
    if pattern == "granite":
        return out * (0.7 + 0.6 * _noise(u, v, seed + 4, 0.015))[:, None]
    if pattern == "leaves":
        return out * (0.6 + 0.8 * _noise(u, v, seed + 5, 0.07))[:, None]
    if pattern == "books":
        shelf = np.abs(v / 0.38 - np.round(v / 0.38)) < 0.06
        spine = np.floor(u / 0.05)
        hue = np.stack([_hash(spine, np.floor(v / 0.38), seed + k) for k in range(3)], 1) * 0.7 + 0.15
        return np.where(shelf[:, None], out * 0.6, hue)
    if pattern in ("panels", "drawers", "door"):
        u0, u1, v0, v1 = extent
        fu = (u - u0) / np.maximum(u1 - u0, 1e-6)
        fv = (v - v0) / np.maximum(v1 - v0, 1e-6)
        if pattern == "drawers":
            line = np.abs(fv * 3 - np.round(fv * 3)) < 0.04
            handle = (np.abs(fu - 0.5) < 0.08) & (np.abs((fv * 3) % 1 - 0.5) < 0.06)
            res = np.where(line[:, None], out * 0.55, out)
            return np.where(handle[:, None], np.full_like(out, 0.25), res)
        if pattern == "panels":
            split = np.abs(fu - 0.5) < 0.015
            handle = (np.abs(fu - 0.45) < 0.02) & (np.abs(fv - 0.55) < 0.12)
            res = np.where(split[:, None], out * 0.5, out)
            return np.where(handle[:, None], np.full_like(out, 0.2), res)
        frame = (fu < 0.06) | (fu > 0.94) | (fv > 0.96)
        panel = ((np.abs(fu - 0.5) > 0.08) & (fu > 0.15) & (fu < 0.85)
                 & (((fv > 0.1) & (fv < 0.45)) | ((fv > 0.55) & (fv < 0.9))))
        knob = ((fu - 0.85) ** 2 * 4 + (fv - 0.47) ** 2) < 0.0012
        res = np.where(frame[:, None], out * 0.7, out)
        res = np.where(panel[:, None], res * 1.15, res)
        return np.where(knob[:, None], np.array([[0.85, 0.75, 0.3]], dtype=np.float32), res)
    if pattern in ("window", "picture", "screen"):
        u0, u1, v0, v1 = extent
        fu = (u - u0) / np.maximum(u1 - u0, 1e-6)
        fv = (v - v0) / np.maximum(v1 - v0, 1e-6)
        frame = (fu < 0.05) | (fu > 0.95) | (fv < 0.05) | (fv > 0.95)
        if pattern == "window":
            sky = np.stack([0.55 + 0.2 * fv, 0.72 + 0.15 * fv, 0.95 + 0 * fv], 1).astype(np.float32)
            cross = (np.abs(fu - 0.5) < 0.025) | (np.abs(fv - 0.5) < 0.025)
            return np.where((frame | cross)[:, None], np.full_like(out, 0.95), sky)
        if pattern == "screen":
            glow = np.stack([0.1 + 0.15 * fu, 0.12 + 0.1 * fv, 0.2 + 0.2 * fu * fv], 1).astype(np.float32)
            return np.where(frame[:, None], np.full_like(out, 0.05), glow)
        # picture: an abstract painting, different for every seed
        rng = np.random.default_rng(seed)
        img = np.tile(np.asarray(rng.uniform(0.2, 0.95, 3), np.float32), (len(u), 1))
        for _ in range(3):
            cx, cy, r = rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), rng.uniform(0.1, 0.3)
            blob = (fu - cx) ** 2 + (fv - cy) ** 2 < r * r
            img = np.where(blob[:, None], np.asarray(rng.uniform(0.0, 1.0, 3), np.float32), img)
        stripe = np.abs(fv - rng.uniform(0.2, 0.8)) < 0.04
        img = np.where(stripe[:, None], np.asarray(rng.uniform(0, 1, 3), np.float32), img)
        return np.where(frame[:, None], np.array([[0.3, 0.22, 0.12]], dtype=np.float32), img)
    raise ValueError(f"unknown pattern {pattern!r}")


_FACE_LIGHT = np.array([0.82, 0.7, 1.0], dtype=np.float32)  # faces normal to x, y, z


def render_view(spec: SceneSpec, cell: tuple[int, int], heading: int, size: int = VIEW_SIZE,
                supersample: int = 2, fov_deg: float = FOV_DEG, return_ids: bool = False):
    """First-person view from a pose.

    Returns ``image: (size, size, 3) uint8`` and, with ``return_ids``, also
    ``ids: (size*s, size*s) int`` giving each supersampled pixel's box index in
    ``spec.boxes`` (-1 floor, -2 ceiling).
    """
    n = size * supersample
    origin, forward = camera_pose(cell, heading)
    d = _rays(forward, n, fov_deg)
    inv = [np.ascontiguousarray(1.0 / d[:, a]) for a in range(3)]  # per-axis arrays: fast elementwise ops
    P = len(d)
    best_t = np.full(P, np.inf)
    best_id = np.full(P, -1, dtype=np.int64)
    best_axis = np.zeros(P, dtype=np.int64)
    boxes = spec.boxes
    for k, b in enumerate(boxes):
        # skip boxes wholly behind the camera
        if max((b.hi[0] - origin[0]) * forward[0] if forward[0] > 0 else (b.lo[0] - origin[0]) * forward[0],
               (b.hi[1] - origin[1]) * forward[1] if forward[1] > 0 else (b.lo[1] - origin[1]) * forward[1]) <= 0:
            continue
        tmins, tmaxs = [], []
        for a in range(3):
            t0 = (b.lo[a] - origin[a]) * inv[a]
            t1 = (b.hi[a] - origin[a]) * inv[a]
            tmins.append(np.minimum(t0, t1))
            tmaxs.append(np.maximum(t0, t1))
        tnear = np.maximum(np.maximum(tmins[0], tmins[1]), tmins[2])
        tfar = np.minimum(np.minimum(tmaxs[0], tmaxs[1]), tmaxs[2])
        hit = (tfar >= tnear) & (tnear > 1e-6) & (tnear < best_t)
        if hit.any():
            best_t[hit] = tnear[hit]
            best_id[hit] = k
            tn = tnear[hit]
            best_axis[hit] = np.where(tmins[0][hit] == tn, 0, np.where(tmins[1][hit] == tn, 1, 2))
    # floor and ceiling planes (every ray that hits no box hits one of them)
    down = d[:, 2] < 0
    t_plane = np.where(down, -origin[2] / d[:, 2], (WALL_HEIGHT - origin[2]) / d[:, 2])
    plane = t_plane < best_t
    best_t[plane] = t_plane[plane]
    best_id[plane] = np.where(down[plane], -1, -2)
    best_axis[plane] = 2
    hit_p = origin[None, :] + best_t[:, None] * d
    rgb = np.zeros((P, 3), dtype=np.float32)
    for k in np.unique(best_id):
        m = best_id == k
        p, ax = hit_p[m], best_axis[m]
        # face coordinates: the two world axes spanning the face
        u = np.where(ax == 0, p[:, 1], p[:, 0])
        v = np.where(ax == 2, p[:, 1], p[:, 2])
        if k == -1:
            pat = {"tiles": "floor_tiles"}.get(spec.floor_pattern, spec.floor_pattern)
            col = shade(pat, spec.floor_color, u, v, seed=spec.seed * 7 + 1) * 0.92
        elif k == -2:
            col = shade("plain", spec.ceiling_color, u, v, seed=spec.seed * 7 + 2)
        else:
            b: Box = boxes[k]
            lo, hi = np.asarray(b.lo), np.asarray(b.hi)
            ui, vi = np.where(ax == 0, 1, 0), np.where(ax == 2, 1, 2)
            extent = (lo[ui], hi[ui], lo[vi], hi[vi])
            col = shade(b.pattern, b.color, u, v, b.seed, extent) * _FACE_LIGHT[ax][:, None]
        rgb[m] = col
    rgb *= (1.0 / (1.0 + 0.035 * best_t))[:, None].astype(np.float32)  # gentle distance fall-off
    img = rgb.reshape(size, supersample, size, supersample, 3).mean((1, 3))
    img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if return_ids:
        return img, best_id.reshape(n, n)
    return img


def view_content(spec: SceneSpec, ids: np.ndarray) -> tuple[float, int]:
    """``(fraction of pixels on furniture or decor, number of distinct such objects)``."""
    kinds = np.array([b.kind in CONTENT_KINDS for b in spec.boxes] + [False, False])
    owner = _box_owner(spec)
    flat = ids.reshape(-1)
    is_content = kinds[flat]  # -1, -2 index the two trailing False entries
    objects = np.unique(owner[flat[is_content]]) if is_content.any() else np.array([])
    return float(is_content.mean()), int(len(objects))


def _box_owner(spec: SceneSpec) -> np.ndarray:
    """Map box index -> object index (furniture parts share their piece's index)."""
    owner = list(range(len(spec.walls) + len(spec.decor)))
    nxt = len(owner)
    for f in spec.furniture:
        owner.extend([nxt] * len(f.boxes))
        nxt += 1
    return np.array(owner + [-1, -2])
