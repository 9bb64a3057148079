"""Analytic synthetic bin scenes: boxes, cylinders (lying and standing) and spheres on the floor of a bin,
ray-cast exactly with a pinhole camera looking down, with depth noise, holes at depth edges and
ground-truth instance masks. Used by the perception tests, `seg2grasp bench-perception` and the demo.

World frame: z up, origin at the centre of the bin floor's inner surface (the project's convention); the
bin's inner walls are at x = +-`BIN_HALF[0]`, y = +-`BIN_HALF[1]`, just outside the default workspace box.
Depth noise grows with the square of the distance, like a time-of-flight camera's:
sigma(z) = noise_m * (z / 0.5 m)^2.

Returned frames are `core.frame.Frame` with `T_world_camera`, `gt_masks` (ids 1..N, 0 = bin) and
`gt_objects` ({"<id>": {"category", "shape", ...}}).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.frame import Frame, Intrinsics

BIN_HALF = (0.30, 0.20)
"""Half extents of the bin's inner floor along world x and y, metres."""
BIN_WALL_HEIGHT = 0.15
"""Height of the bin's walls above its floor, metres."""


def _rot_z(yaw: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Box:
    """An oriented box: centre (3,), rotation (3, 3) whose columns are its axes, half extents (3,)."""

    center: npt.NDArray[np.float64]
    rotation: npt.NDArray[np.float64]
    half: npt.NDArray[np.float64]
    category: str = "box"

    def bounding_radius(self) -> float:
        return float(np.linalg.norm(self.half))

    def intersect(
        self, o: npt.NDArray[np.float64], d: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Ray hits: distance parameter t (n,) (inf: miss) and world normals (n, 3), rays o + t d."""
        ol = (o - self.center) @ self.rotation
        dl = d @ self.rotation
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(dl == 0, 1e-30, dl)
            t1 = (-self.half - ol) * inv
            t2 = (self.half - ol) * inv
        tn = np.minimum(t1, t2)
        tf = np.maximum(t1, t2)
        axis = np.argmax(tn, axis=1)
        t_near = tn[np.arange(len(d)), axis]
        t_far = tf.min(axis=1)
        hit = (t_far >= t_near) & (t_near > 1e-6)
        t = np.where(hit, t_near, np.inf)
        sign = -np.sign(dl[np.arange(len(d)), axis])
        normals = self.rotation[:, axis].T * sign[:, None]
        return t, normals


@dataclass
class Cylinder:
    """A finite cylinder: centre (3,), unit axis (3,), radius, half length."""

    center: npt.NDArray[np.float64]
    axis: npt.NDArray[np.float64]
    radius: float
    half_length: float
    category: str = "can"

    def bounding_radius(self) -> float:
        return math.hypot(self.radius, self.half_length)

    def _frame(self) -> npt.NDArray[np.float64]:
        a = self.axis / np.linalg.norm(self.axis)
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, a)
        x /= np.linalg.norm(x)
        y = np.cross(a, x)
        return np.stack([x, y, a], axis=1)

    def intersect(
        self, o: npt.NDArray[np.float64], d: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Ray hits: distance parameter t (n,) (inf: miss) and world normals (n, 3)."""
        r = self._frame()
        ol = (o - self.center) @ r
        dl = d @ r
        a = dl[:, 0] ** 2 + dl[:, 1] ** 2
        b = 2.0 * (ol[..., 0] * dl[:, 0] + ol[..., 1] * dl[:, 1])
        c = ol[..., 0] ** 2 + ol[..., 1] ** 2 - self.radius**2
        disc = b * b - 4 * a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        zs = ol[..., 2] + ts * dl[:, 2]
        side = (disc >= 0) & (a > 1e-12) & (ts > 1e-6) & (np.abs(zs) <= self.half_length)
        t_side = np.where(side, ts, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            cap_sign = -np.sign(dl[:, 2])
            tc = (cap_sign * self.half_length - ol[..., 2]) / dl[:, 2]
        xc = ol[..., 0] + tc * dl[:, 0]
        yc = ol[..., 1] + tc * dl[:, 1]
        cap = (np.abs(dl[:, 2]) > 1e-12) & (tc > 1e-6) & (xc**2 + yc**2 <= self.radius**2)
        t_cap = np.where(cap, tc, np.inf)
        t = np.minimum(t_side, t_cap)
        pl = ol + np.where(side, ts, 0.0)[:, None] * dl
        n_side = np.stack([pl[:, 0], pl[:, 1], np.zeros(len(d))], axis=1) / self.radius
        n_cap = np.zeros((len(d), 3))
        n_cap[:, 2] = cap_sign
        nl = np.where((t_cap < t_side)[:, None], n_cap, n_side)
        return t, nl @ r.T


@dataclass
class Sphere:
    """A sphere: centre (3,), radius."""

    center: npt.NDArray[np.float64]
    radius: float
    category: str = "ball"

    def bounding_radius(self) -> float:
        return self.radius

    def intersect(
        self, o: npt.NDArray[np.float64], d: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Ray hits: distance parameter t (n,) (inf: miss) and world normals (n, 3)."""
        oc = o - self.center
        a = np.einsum("ij,ij->i", d, d)
        b = 2.0 * (d @ oc)
        c = float(oc @ oc) - self.radius**2
        disc = b * b - 4 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        hit = (disc >= 0) & (t > 1e-6)
        t = np.where(hit, t, np.inf)
        p = o + np.where(hit, t, 0.0)[:, None] * d
        return t, (p - self.center) / self.radius


Primitive = Box | Cylinder | Sphere


def look_down_pose(height: float, tilt_deg: float = 0.0) -> npt.NDArray[np.float64]:
    """T_world_camera of a camera `height` metres above the bin floor's centre looking down (camera x along
    world x, camera y along world -y), optionally tilted about world x by `tilt_deg` while still aiming
    at the floor's centre."""
    r = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    a = math.radians(tilt_deg)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    t = np.eye(4)
    t[:3, :3] = tilt @ r
    t[:3, 3] = tilt @ np.array([0.0, 0.0, height])
    return t


def default_intrinsics(width: int = 640, height: int = 576) -> Intrinsics:
    """A time-of-flight-like camera (about 65 x 60 degrees field of view, square pixels)."""
    f = 504.0 * width / 640.0
    return Intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass
class _Rect:
    """An axis-aligned rectangle (the bin's faces, the table): coordinate `axis` equals `value`, the other
    two coordinates within `lo`..`hi` (3,), seen from the side its `normal` (3,) points to."""

    axis: int
    value: float
    lo: npt.NDArray[np.float64]
    hi: npt.NDArray[np.float64]
    normal: npt.NDArray[np.float64]

    def intersect(
        self, o: npt.NDArray[np.float64], d: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.value - o[self.axis]) / d[:, self.axis]
        hit = (t > 1e-6) & (d @ self.normal < 0)
        for a in range(3):
            if a != self.axis:
                c = o[a] + t * d[:, a]
                hit &= (c >= self.lo[a]) & (c <= self.hi[a])
        return np.where(hit, t, np.inf), np.broadcast_to(self.normal, d.shape)


def _bin_parts() -> list[_Rect]:
    """The bin's floor, the inner faces and rims of its 1 cm walls, and the table 5 cm below the floor."""
    hx, hy = BIN_HALF
    wt = 0.01
    top = BIN_WALL_HEIGHT
    inf = 10.0

    def rect(axis: int, value: float, lo: tuple, hi: tuple, normal: tuple) -> _Rect:
        return _Rect(axis, value, np.array(lo, float), np.array(hi, float), np.array(normal, float))

    return [
        rect(2, 0.0, (-hx, -hy, 0), (hx, hy, 0), (0, 0, 1)),
        rect(0, hx, (0, -hy, 0), (0, hy, top), (-1, 0, 0)),
        rect(0, -hx, (0, -hy, 0), (0, hy, top), (1, 0, 0)),
        rect(1, hy, (-hx, 0, 0), (hx, 0, top), (0, -1, 0)),
        rect(1, -hy, (-hx, 0, 0), (hx, 0, top), (0, 1, 0)),
        rect(2, top, (hx, -hy - wt, 0), (hx + wt, hy + wt, 0), (0, 0, 1)),  # the four rims
        rect(2, top, (-hx - wt, -hy - wt, 0), (-hx, hy + wt, 0), (0, 0, 1)),
        rect(2, top, (-hx, hy, 0), (hx, hy + wt, 0), (0, 0, 1)),
        rect(2, top, (-hx, -hy - wt, 0), (hx, -hy, 0), (0, 0, 1)),
        rect(2, -0.05, (-inf, -inf, 0), (inf, inf, 0), (0, 0, 1)),
    ]


def render(
    objects: list[Primitive],
    intrinsics: Intrinsics | None = None,
    T_world_camera: npt.NDArray[np.float64] | None = None,
    noise_m: float = 0.001,
    edge_dropout: float = 0.3,
    seed: int = 0,
    with_bin: bool = True,
) -> Frame:
    """Ray-cast `objects` (ids 1..N in order) inside the bin into an RGB-D frame with ground truth.

    `noise_m`: depth noise sigma at 0.5 m (grows with z^2); `edge_dropout`: the probability that a pixel
    next to a depth jump of more than 1 cm reads 0 (the holes of a time-of-flight camera).
    """
    k = intrinsics or default_intrinsics()
    pose = look_down_pose(0.5) if T_world_camera is None else np.asarray(T_world_camera, float)
    rng = np.random.default_rng(seed)
    h, w = k.height, k.width
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], axis=-1).reshape(-1, 3)
    rot = pose[:3, :3]
    origin = pose[:3, 3]
    d_world = d_cam @ rot.T
    n_pix = h * w
    depth = np.full(n_pix, np.inf)
    normal = np.zeros((n_pix, 3))
    ident = np.zeros(n_pix, np.int32)  # 0 nothing, -1 bin/table, i object id
    parts: list[tuple[int, Primitive | _Rect]] = [(-1, b) for b in (_bin_parts() if with_bin else [])]
    parts += [(i + 1, o) for i, o in enumerate(objects)]
    for ident_value, prim in parts:
        if isinstance(prim, _Rect):  # the bin: every pixel, a constant normal
            t, _ = prim.intersect(origin, d_world)
            closer = t < depth
            depth[closer] = t[closer]
            normal[closer] = prim.normal
            ident[closer] = ident_value
            continue
        idx = _pixels_near(prim, pose, k)
        t, n = prim.intersect(origin, d_world[idx])
        closer = t < depth[idx]
        sel = idx[closer]
        depth[sel] = t[closer]
        normal[sel] = n[closer]
        ident[sel] = ident_value
    depth = depth.reshape(h, w)
    ident = ident.reshape(h, w)
    normal = normal.reshape(h, w, 3)
    hit = np.isfinite(depth)
    true_depth = np.where(hit, depth, 0.0)

    colors = _colors(len(objects), rng)
    light = np.array([0.3, -0.2, 1.0])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(normal @ light, 0.0, 1.0)
    base = np.full((h, w, 3), 0.55)
    base[ident == -1] = (0.62, 0.60, 0.52)
    for i in range(len(objects)):
        base[ident == i + 1] = colors[i]
    color = np.clip(base * shade[..., None] * 255.0 + rng.normal(0, 2.0, (h, w, 3)), 0, 255).astype(np.uint8)

    sigma = noise_m * (true_depth / 0.5) ** 2
    noisy = true_depth + rng.normal(0.0, 1.0, true_depth.shape) * sigma
    if edge_dropout > 0:
        jump = np.zeros((h, w), bool)
        dx = np.abs(np.diff(true_depth, axis=1)) > 0.01
        dy = np.abs(np.diff(true_depth, axis=0)) > 0.01
        jump[:, 1:] |= dx
        jump[:, :-1] |= dx
        jump[1:, :] |= dy
        jump[:-1, :] |= dy
        noisy[jump & (rng.random((h, w)) < edge_dropout)] = 0.0
    noisy[~hit] = 0.0
    gt = np.where(ident > 0, ident, 0).astype(np.uint16)
    gt_objects = {str(i + 1): _describe(o) for i, o in enumerate(objects)}
    return Frame(
        color=color,
        depth=noisy.astype(np.float32),
        intrinsics=k,
        T_world_camera=pose,
        gt_masks=gt,
        gt_objects=gt_objects,
        meta={"source": "synthetic", "seed": seed},
    )


def _pixels_near(prim: Primitive, pose: npt.NDArray[np.float64], k: Intrinsics) -> npt.NDArray[np.intp]:
    """Flat indices of the pixels inside the projected bounding sphere's square (a conservative cull)."""
    center = prim.center
    radius = prim.bounding_radius()
    c_cam = pose[:3, :3].T @ (center - pose[:3, 3])
    z = c_cam[2]
    if z - radius <= 0.01:
        return np.arange(k.width * k.height)
    u = k.fx * c_cam[0] / z + k.cx
    v = k.fy * c_cam[1] / z + k.cy
    r_px = k.fx * radius / (z - radius) + 3
    u0, u1 = max(0, int(u - r_px)), min(k.width, int(u + r_px) + 1)
    v0, v1 = max(0, int(v - r_px)), min(k.height, int(v + r_px) + 1)
    if u0 >= u1 or v0 >= v1:
        return np.zeros(0, np.intp)
    vv, uu = np.meshgrid(np.arange(v0, v1), np.arange(u0, u1), indexing="ij")
    return (vv * k.width + uu).ravel()


def _colors(n: int, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    hues = (np.arange(n) * 0.618034 + rng.random()) % 1.0
    out = np.zeros((n, 3))
    for i, hue in enumerate(hues):
        x = hue * 6
        c = 0.75
        m = 0.15
        sector = int(x) % 6
        f = x - int(x)
        rgb = [
            (c, c * f, 0),
            (c * (1 - f), c, 0),
            (0, c, c * f),
            (0, c * (1 - f), c),
            (c * f, 0, c),
            (c, 0, c * (1 - f)),
        ]
        out[i] = np.array(rgb[sector]) + m
    return out


def _describe(o: Primitive) -> dict[str, object]:
    if isinstance(o, Box):
        return {
            "category": o.category,
            "shape": "box",
            "size": [round(float(2 * x), 4) for x in o.half],
            "center": [round(float(x), 4) for x in o.center],
        }
    if isinstance(o, Cylinder):
        standing = abs(float(o.axis[2])) > 0.9
        return {
            "category": o.category,
            "shape": "cylinder_standing" if standing else "cylinder_lying",
            "radius": round(o.radius, 4),
            "length": round(2 * o.half_length, 4),
            "center": [round(float(x), 4) for x in o.center],
        }
    return {
        "category": o.category,
        "shape": "sphere",
        "radius": round(o.radius, 4),
        "center": [round(float(x), 4) for x in o.center],
    }


SHAPES = ("box", "cylinder_lying", "cylinder_standing", "sphere")


def random_objects(
    n_objects: int,
    seed: int,
    shapes: tuple[str, ...] = SHAPES,
    margin_m: float = 0.03,
    gap_m: float = 0.015,
) -> list[Primitive]:
    """`n_objects` primitives resting on the bin floor without overlapping footprints (a sparse bin).

    Each footprint keeps `gap_m` from the others and `margin_m` from the walls; when no free place is
    found the objects shrink a little and placement retries, so any count up to about 25 fits.
    """
    rng = np.random.default_rng(seed)
    hx, hy = BIN_HALF
    res = 0.005
    gx = np.arange(-hx + res / 2, hx, res)
    gy = np.arange(-hy + res / 2, hy, res)
    cx, cy = np.meshgrid(gx, gy)
    occupied = np.zeros(cx.shape, bool)
    objects: list[Primitive] = []
    scale = 1.0
    attempts = 0
    offset = int(rng.integers(len(shapes)))
    while len(objects) < n_objects:
        attempts += 1
        if attempts % 300 == 0:
            scale *= 0.9
        shape = shapes[(len(objects) + offset) % len(shapes)]  # a balanced mix of shapes
        yaw = float(rng.uniform(0, math.pi))
        if shape == "box":
            half = (
                np.array([rng.uniform(0.025, 0.06), rng.uniform(0.02, 0.045), rng.uniform(0.015, 0.05)])
                * scale
            )
            foot = ("rect", half[0], half[1])
        elif shape == "cylinder_lying":
            r, hl = rng.uniform(0.025, 0.04) * scale, rng.uniform(0.04, 0.07) * scale
            foot = ("rect", hl, r)
        elif shape == "cylinder_standing":
            r, hl = rng.uniform(0.025, 0.04) * scale, rng.uniform(0.03, 0.07) * scale
            foot = ("circle", r, r)
        else:
            r = rng.uniform(0.025, 0.045) * scale
            foot = ("circle", r, r)
        reach = math.hypot(foot[1], foot[2]) if foot[0] == "rect" else foot[1]
        x = rng.uniform(-hx + margin_m + reach, hx - margin_m - reach) if hx - margin_m > reach else 0.0
        y = rng.uniform(-hy + margin_m + reach, hy - margin_m - reach) if hy - margin_m > reach else 0.0
        cells = _footprint(cx - x, cy - y, foot, yaw, gap_m)
        if np.any(cells & occupied):
            continue
        occupied |= _footprint(cx - x, cy - y, foot, yaw, 0.0)
        rz = _rot_z(yaw)
        if shape == "box":
            objects.append(Box(np.array([x, y, half[2]]), rz, half, "box"))
        elif shape == "cylinder_lying":
            objects.append(Cylinder(np.array([x, y, r]), rz[:, 0], r, hl, "can"))
        elif shape == "cylinder_standing":
            objects.append(Cylinder(np.array([x, y, hl]), np.array([0.0, 0.0, 1.0]), r, hl, "bottle"))
        else:
            objects.append(Sphere(np.array([x, y, r]), r, "ball"))
    return objects


def _footprint(
    dx: npt.NDArray[np.float64], dy: npt.NDArray[np.float64], foot: tuple, yaw: float, grow: float
) -> npt.NDArray[np.bool_]:
    kind, a, b = foot
    if kind == "circle":
        return dx**2 + dy**2 <= (a + grow) ** 2
    c, s = math.cos(yaw), math.sin(yaw)
    lx = c * dx + s * dy
    ly = -s * dx + c * dy
    return (np.abs(lx) <= a + grow) & (np.abs(ly) <= b + grow)


def synthetic_scene(
    n_objects: int,
    seed: int,
    width: int = 640,
    height: int = 576,
    camera_height: float = 0.5,
    noise_m: float = 0.001,
    edge_dropout: float = 0.3,
    shapes: tuple[str, ...] = SHAPES,
) -> Frame:
    """A sparse bin of `n_objects` random primitives seen from `camera_height` above the floor's centre."""
    objects = random_objects(n_objects, seed, shapes)
    return render(
        objects,
        default_intrinsics(width, height),
        look_down_pose(camera_height),
        noise_m=noise_m,
        edge_dropout=edge_dropout,
        seed=seed,
    )
