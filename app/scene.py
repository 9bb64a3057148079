"""The viser 3D scene of the dashboard, drawn from the controller's `Snapshot`s.

What is drawn (scene node names in brackets):
- the latest frame's point cloud [/cloud], voxel-downsampled to `app.cloud_voxel_m`, float16 positions and
  uint8 colours, re-sent only when the frame or the colour mode changes; colours by image, by instance
  (every mask gets its colour) or by one score term S_theta / S_d / S_g of the nearest candidate;
- the workspace box [/workspace] and the camera frustum [/camera];
- every object's suction candidates as one batched mesh coloured by FinalScore (Eq. 2) [/candidates/valid]
  and the rejected ones coloured by reason [/candidates/rejected];
- the target's chosen point SP_opt with its normal arrow NV_opt and the cup's disc [/chosen/*];
- a label above each object with its confidence; the target marked; `unknown` shown as such [/labels/*];
- the UR5e twin from the live joint states, real meshes and the tool to scale (`app.twin`) [/robot,
  /robot_tool, /robot_held], and the planned path of the offered pick [/plan].

Clicks come back as rays (point clouds cannot be clicked): `pick_object(ray)` finds the first cloud point
near the ray and the mask it belongs to, and `app.drawing.describe` says what is there (score and its three
terms w_theta*S_theta, w_d*S_d, w_g*S_g, or the reason a candidate or object was rejected).

Threads: `render` runs on the controller thread; `set_color_mode` on viser's thread pool (a GUI callback);
`update_twin` on the twin thread. A lock serialises them; viser handles may be updated from any thread and
`server.atomic()` sends one render's messages in one websocket frame.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import viser

from app.drawing import (
    REASON_COLORS,
    Cloud,
    box_edges,
    declutter,
    disc,
    instance_colors,
    object_label,
    octahedron,
    score_colors,
    voxel_downsample,
    wxyz_from_matrix,
)
from app.twin import Twin
from core.config import CellConfig
from pipeline.ranking import Ranking
from pipeline.result import REASONS

ColorMode = Literal["image", "instance", "S_theta", "S_d", "S_g"]
COLOR_MODES: tuple[ColorMode, ...] = ("image", "instance", "S_theta", "S_d", "S_g")
MAX_CANDIDATES = 4000
"""At most this many valid and this many rejected candidates are drawn (evenly subsampled)."""


class Scene:
    """Draws snapshots into a viser server's shared scene (see the module docstring for threads)."""

    def __init__(self, server: viser.ViserServer, cfg: CellConfig) -> None:
        self.server = server
        self.cfg = cfg
        self.color_mode: ColorMode = "image"
        self.cloud: Cloud | None = None
        self.cloud_labels: npt.NDArray[np.int32] | None = None
        """Mask id of each cloud point (0 = background), (N,)."""
        self.cloud_bytes = 0
        """Bytes of the last point-cloud update (positions float16 + colours uint8)."""
        self.cloud_key: tuple[int, str] | None = None
        self.snapshot: Any = None
        self.last_render_ms = 0.0
        self._lock = threading.RLock()
        self._handles: dict[str, Any] = {}
        self._drawn: dict[str, Any] = {}
        """What each part of the scene was last drawn from (`_unchanged`): a redraw sends only changes."""
        self._mesh_v, self._mesh_f = octahedron(0.004)
        ws = cfg.workspace
        server.scene.set_up_direction("+z")
        # No shadows: they add nothing to reading a bin, and a browser without a GPU (software WebGL) spends
        # most of each frame on them, which makes every control of the page answer late.
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        # The first view looks over the bin from the side opposite the robot (its base is at
        # robot.base_in_world, y < 0 by default), so the twin stands behind the bin, not in front of it.
        server.initial_camera.position, server.initial_camera.look_at = initial_view(cfg)
        server.scene.add_line_segments(
            "/workspace", box_edges(ws.min, ws.max), (60, 160, 60), thickness=0.003
        )
        server.scene.add_grid(
            "/floor", width=2.0, height=2.0, position=(0, -0.3, ws.min[2] - 0.001), shadow_opacity=0.0
        )
        self.twin: Twin | None = None
        self._places_key: tuple | None = None
        self._place_labels: list[tuple[tuple[float, float, float], str]] = []
        """The trays' labels (position, text): object labels keep clear of them."""

    @property
    def T_world_base(self) -> npt.NDArray[np.float64]:  # noqa: N802 - a transform's name
        """The robot base in the world (plans and joint frames are in the base frame), as the cell file
        (or a world frame accepted since) says."""
        return self.cfg.robot.T_world_base()

    # controller thread

    def render(self, snap: Any) -> None:
        """Redraw what `snap.changed` says changed; the cloud only when the frame or colour mode changed."""
        t0 = time.perf_counter()
        with self._lock, self.server.atomic():
            self.snapshot = snap
            if snap.frame is not None and snap.ranking is not None:
                if self.cloud_key != (snap.frame_id, self.color_mode):
                    self._draw_cloud(snap)
                if snap.changed == "frame":
                    self._draw_camera(snap)
                if snap.changed in ("frame", "rerank"):
                    self._draw_candidates(snap)
                self._draw_choice(snap)
                self._draw_labels(snap)
                self._draw_plan(snap)
        self.server.flush()
        self.last_render_ms = (time.perf_counter() - t0) * 1e3

    def _draw_cloud(self, snap: Any) -> None:
        frame, result = snap.frame, snap.ranking.result
        pts = result.points if result.points is not None else frame.points_world()
        self.cloud = voxel_downsample(pts, frame.valid, self.cfg.app.cloud_voxel_m)
        r, c = self.cloud.pixels[:, 0], self.cloud.pixels[:, 1]
        if result.masks is not None:
            ids = result.masks.astype(np.int32)
            known = np.zeros(int(ids.max()) + 1, bool)
            known[[o.id for o in result.objects if o.id <= ids.max()]] = True
            ids[~known[ids]] = 0  # masks dropped by the pipeline are background here
        else:
            ids = np.zeros(frame.shape, np.int32)
            for o in result.objects:
                ids[o.mask] = o.id
        self.cloud_labels = ids[r, c]
        colors = self._colors(frame, snap.ranking, ids, r, c)
        p16 = self.cloud.points.astype(np.float16)
        self.server.scene.add_point_cloud(
            "/cloud", p16, colors, point_size=self.cfg.app.cloud_voxel_m * 1.2, point_shape="square"
        )
        self.cloud_bytes = p16.nbytes + colors.nbytes
        self.cloud_key = (snap.frame_id, self.color_mode)

    def _colors(
        self, frame: Any, ranking: Ranking, ids: np.ndarray, r: np.ndarray, c: np.ndarray
    ) -> npt.NDArray[np.uint8]:
        mode = self.color_mode
        if mode == "image":
            return np.ascontiguousarray(frame.color[r, c])
        if mode == "instance":
            lab = ids[r, c]
            pal = instance_colors(int(ids.max()) + 1)
            out = (frame.color[r, c] // 3).astype(np.uint8)
            m = lab > 0
            out[m] = pal[lab[m]]
            return out
        # Each object's points take the term of their nearest valid candidate (in pixels, within a few
        # candidate strides); background and points far from any candidate are grey.
        from scipy.spatial import cKDTree

        term = COLOR_MODES.index(mode) - 2
        reach = 3.0 * max(1, self.cfg.grasp.candidate_stride_px)
        lab = ids[r, c]
        vals = np.full(len(r), np.nan, np.float32)
        for o in ranking.objects:
            cand = o.candidates
            ok = o.reason == 0 if len(cand) else np.zeros(0, bool)
            sel = np.nonzero(lab == o.id)[0]
            if not ok.any() or not len(sel):
                continue
            d, j = cKDTree(cand.pixels[ok]).query(np.stack([r[sel], c[sel]], -1), distance_upper_bound=reach)
            hit = np.isfinite(d)
            vals[sel[hit]] = cand.terms[ok][j[hit], term]
        out = score_colors(vals)
        out[np.isnan(vals)] = (90, 90, 90)
        return out

    def _draw_camera(self, snap: Any) -> None:
        frame = snap.frame
        if frame.T_world_camera is None:
            return
        k = frame.intrinsics
        fov = 2 * np.arctan2(k.height / 2, k.fy)
        t = frame.T_world_camera
        self.server.scene.add_camera_frustum(
            "/camera",
            fov=float(fov),
            aspect=k.width / k.height,
            scale=0.1,
            thickness=0.002,
            color=(30, 30, 200),
            wxyz=wxyz_from_matrix(t[:3, :3]),
            position=tuple(float(x) for x in t[:3, 3]),
        )

    def _draw_candidates(self, snap: Any) -> None:
        w = snap.weights
        valid_p, valid_s, rej_p, rej_c = [], [], [], []
        for o in snap.ranking.objects:
            cand = o.candidates
            if not len(cand):
                continue
            ok = o.reason == 0
            # Drawn a little off the surface along its normal, so the cloud's points do not hide them.
            above = cand.points + cand.normals * np.float32(self.cfg.app.cloud_voxel_m)
            valid_p.append(above[ok])
            valid_s.append(cand.terms[ok].astype(np.float64) @ w.as_array())
            rej_p.append(above[~ok])
            rej_c.append(o.reason[~ok])
        self._batched("/candidates/valid", valid_p, lambda s: score_colors(s), valid_s)
        self._batched(
            "/candidates/rejected",
            rej_p,
            lambda codes: np.array([REASON_COLORS[REASONS[int(x)]] for x in codes], np.uint8).reshape(-1, 3),
            rej_c,
        )

    def _batched(self, name: str, pts: list, color_fn: Any, vals: list) -> None:
        if not pts or sum(len(p) for p in pts) == 0:
            self._hide(name)
            return
        p = np.concatenate(pts).astype(np.float32)
        v = np.concatenate(vals)
        if len(p) > MAX_CANDIDATES:
            keep = np.linspace(0, len(p) - 1, MAX_CANDIDATES).astype(int)
            p, v = p[keep], v[keep]
        n = len(p)
        self._handles[name] = self.server.scene.add_batched_meshes_simple(
            name,
            self._mesh_v,
            self._mesh_f,
            batched_wxyzs=np.tile(np.array([1.0, 0, 0, 0], np.float32), (n, 1)),
            batched_positions=p,
            batched_colors=color_fn(v),
            cast_shadow=False,
            receive_shadow=False,
            lod="off",
        )

    def _unchanged(self, part: str, key: Any) -> bool:
        """Whether `part` was last drawn with `key` (then nothing is sent); else remember `key`."""
        if self._drawn.get(part) == key:
            return True
        self._drawn[part] = key
        return False

    def _draw_choice(self, snap: Any) -> None:
        target = snap.ranking.object(snap.target)
        pickable = target is not None and target.pickable
        key = (snap.frame_id, snap.target, target.best if pickable else None, snap.grasp.cup_radius_m)
        if self._unchanged("choice", key):
            return
        if target is None or not target.pickable:
            for n in ("/chosen/point", "/chosen/normal", "/chosen/cup"):
                self._hide(n)
            return
        p, nrm = target.point()
        h = self._handles
        h["/chosen/point"] = self.server.scene.add_icosphere(
            "/chosen/point", radius=0.009, color=(255, 30, 30), position=tuple(p)
        )
        h["/chosen/normal"] = self.server.scene.add_arrows(
            "/chosen/normal",
            np.array([[p, p + 0.06 * nrm]], np.float32),
            (255, 30, 30),
            shaft_radius=0.002,
            head_radius=0.005,
            head_length=0.012,
        )
        v, f = disc(p, nrm, snap.grasp.cup_radius_m)
        h["/chosen/cup"] = self.server.scene.add_mesh_simple(
            "/chosen/cup", v, f, color=(255, 120, 120), opacity=0.6, side="double"
        )

    def _draw_labels(self, snap: Any) -> None:
        # The target's label first (it keeps its place), the others lifted where they would cover one
        # already placed, or a tray's, in the first view.
        objs = sorted(snap.ranking.objects, key=lambda o: (o.id != snap.target, -float(o.centroid[2])))
        texts = [object_label(o, o.id == snap.target) for o in objs]
        eye, look = initial_view(self.cfg, DESK_ASPECT)
        at = declutter([o.centroid + (0, 0, 0.03) for o in objs], texts, eye, look, self._place_labels)
        labels = {o.id: (t, tuple(float(x) for x in p)) for o, t, p in zip(objs, texts, at, strict=True)}
        if self._unchanged("labels", labels):
            return
        for oid, (text, pos) in labels.items():
            self._handles[f"/labels/{oid}"] = self.server.scene.add_label(
                f"/labels/{oid}", text, position=pos
            )
        # Labels of objects from an earlier frame are removed.
        keep = {f"/labels/{o.id}" for o in snap.ranking.objects}
        for name in [n for n in self._handles if n.startswith("/labels/") and n not in keep]:
            self._hide(name)

    def _draw_plan(self, snap: Any) -> None:
        plan = snap.plan
        if self._unchanged("plan", plan.id if plan is not None else None):
            return
        if plan is None or not getattr(plan, "waypoints", None):
            self._hide("/plan")
            return
        pts = np.array([self._world(wp.pose[:3]) for wp in plan.waypoints])
        segs = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
        self._handles["/plan"] = self.server.scene.add_line_segments(
            "/plan", segs, (255, 150, 0), thickness=0.004
        )

    def draw_places(self, places: list[tuple[str, tuple[float, float, float]]]) -> None:
        """The place trays [/places/*]: a 16 cm square on the floor under each (name, place) with the
        name above it, redrawn only when the list changed (controller thread)."""
        key = tuple((n, tuple(round(float(x), 4) for x in p)) for n, p in places)
        with self._lock:
            if key == self._places_key:
                return
            for name in [n for n in self._handles if n.startswith("/places/")]:
                self._hide(name)
            for i, (name, p) in enumerate(key):
                x, y, z = p
                half = 0.08
                sq = np.array(
                    [
                        [x - half, y - half, 0.0],
                        [x + half, y - half, 0.0],
                        [x + half, y + half, 0.0],
                        [x - half, y + half, 0.0],
                    ],
                    np.float32,
                )
                segs = np.stack([sq, np.roll(sq, -1, axis=0)], axis=1)
                self._handles[f"/places/{i}/tray"] = self.server.scene.add_line_segments(
                    f"/places/{i}/tray", segs, (90, 90, 90), thickness=0.004
                )
                self._handles[f"/places/{i}/label"] = self.server.scene.add_label(
                    f"/places/{i}/label", f"tray: {name}", position=(x, y, 0.02)
                )
            self._place_labels = [((x, y, 0.02), f"tray: {name}") for name, (x, y, _) in key]
            self._places_key = key

    def _world(self, p_base: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """A point of the robot base frame in the world."""
        return self.T_world_base[:3, :3] @ np.asarray(p_base, float) + self.T_world_base[:3, 3]

    def _hide(self, name: str) -> None:
        handle = self._handles.pop(name, None)
        if handle is not None:
            handle.remove()

    # twin thread

    def update_twin(self, q: npt.ArrayLike, holding: bool = False, cup_radius_m: float | None = None) -> None:
        """Draw the UR5e twin at joint angles q (6,) (`app.twin`: built at the first call, about a second)."""
        with self._lock, self.server.atomic():  # links, tool and marker in one websocket frame
            if self.twin is None:
                self.twin = Twin(self.server, self.cfg)
            self.twin.update(q, holding, cup_radius_m)

    # viser thread pool

    def set_color_mode(self, mode: str) -> None:
        """Switch the cloud's colouring (a view setting, not cell state) and re-send the cloud."""
        if mode not in COLOR_MODES:
            raise ValueError(f"colour mode must be one of {', '.join(COLOR_MODES)}")
        with self._lock:
            self.color_mode = mode  # type: ignore[assignment]
            if self.snapshot is not None and self.snapshot.frame is not None:
                with self.server.atomic():
                    self._draw_cloud(self.snapshot)

    def pick_object(
        self, ray_origin: npt.ArrayLike, ray_direction: npt.ArrayLike, radius: float | None = None
    ) -> tuple[int, npt.NDArray[np.float64]] | None:
        """The mask id and world point of the first cloud point within `radius` of a click ray (default:
        1.5 voxels, at least 8 mm), or None (id 0 = background). Any thread."""
        if radius is None:
            radius = max(0.008, 1.5 * self.cfg.app.cloud_voxel_m)
        with self._lock:
            cloud, labels = self.cloud, self.cloud_labels
        if cloud is None or labels is None or not len(cloud.points):
            return None
        o = np.asarray(ray_origin, float)
        d = np.asarray(ray_direction, float)
        d = d / (np.linalg.norm(d) + 1e-12)
        rel = cloud.points.astype(np.float64) - o
        t = rel @ d
        dist = np.linalg.norm(rel - t[:, None] * d, axis=1)
        near = np.nonzero((dist < radius) & (t > 0))[0]
        if not len(near):
            return None
        i = near[np.argmin(t[near])]
        return int(labels[i]), cloud.points[i].astype(np.float64)


DESK_ASPECT = 1.1
"""The canvas of a desktop browser beside the docked panel (width / height): labels are kept apart in the
first view of that canvas."""
PORTRAIT_BAND = (0.12, 0.37)
"""Where the bin goes on a phone held upright (fractions of the height from the top): below the Stop strip,
above the panel's bottom sheet."""
PHONE_MAX_WIDTH_PX = 576
"""viser's phone layout (its panel a sheet over the bottom of a full-width canvas) is used up to this
viewport width (Mantine's `xs` breakpoint, 36em); wider, the panel is docked beside the canvas."""


def initial_view(
    cfg: CellConfig, aspect: float = 1.6, fov_y: float = np.deg2rad(75.0), sheet: bool = False
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The browser's first camera (position, look-at), world frame: above the bin's side away from the
    robot base, looking down at the bin at about 45 degrees, as near as lets the whole bin fit a canvas of
    `aspect` (width / height) and vertical field of view `fov_y` (radians; viser's browser default 75°).
    With `sheet` (a phone held upright: the panel is a sheet over the bottom of the canvas) the bin fits
    `PORTRAIT_BAND`, the part of the screen the phone layout leaves free."""
    lo, hi = np.asarray(cfg.workspace.min, float), np.asarray(cfg.workspace.max, float)
    centre = (lo + hi) / 2.0
    centre[2] = lo[2]
    base = cfg.robot.T_world_base()[:3, 3]
    away = centre[:2] - base[:2]
    away = away / np.linalg.norm(away) if np.linalg.norm(away) > 1e-6 else np.array([0.0, 1.0])
    offset = np.array([away[0] * 0.8, away[1] * 0.8, 0.8])
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    band = PORTRAIT_BAND if sheet and aspect < 1.0 else (0.06, 0.94)
    ndc_top, ndc_bottom = 1.0 - 2.0 * band[0], 1.0 - 2.0 * band[1]
    tan_y = np.tan(fov_y / 2.0)
    tan_x = tan_y * aspect
    for k in np.arange(0.6, 8.0, 0.05):  # nearest first
        for drop in np.linspace(0.0, 0.6 * k, 25):
            look = centre - np.array([away[0], away[1], 0.0]) * 0.1 - np.array([0.0, 0.0, drop])
            pos = centre + offset * k
            f = look - pos
            f /= np.linalg.norm(f)
            r = np.cross(f, (0.0, 0.0, 1.0))
            r /= np.linalg.norm(r)
            u = np.cross(r, f)
            rel = corners - pos
            depth = rel @ f
            x, y = (rel @ r) / (depth * tan_x), (rel @ u) / (depth * tan_y)
            if np.all(np.abs(x) <= 0.92) and y.max() <= ndc_top and y.min() >= ndc_bottom:
                return tuple(float(v) for v in pos), tuple(float(v) for v in look)  # type: ignore[return-value]
    pos, look = centre + offset, centre
    return tuple(float(v) for v in pos), tuple(float(v) for v in look)  # type: ignore[return-value]
