"""Hand-eye calibration with a ChArUco board: the board, its detection and pose, the solvers, the poses.

Unknowns, for both set-ups, in one equation per robot pose i: `A_i Y = X B_i`, where B_i = T_cam_board_i
(the board seen by the camera, solvePnP) and
- eye-to-hand (camera fixed, board on the tool): A_i = T_base_tool_i, X = T_base_camera, Y = T_tool_board;
- eye-in-hand (camera on the wrist, board fixed): A_i = T_tool_base_i (the pose inverted), X = T_tool_camera,
  Y = T_base_board.
OpenCV's `calibrateHandEye` (TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS) and `calibrateRobotWorldHandEye`
(SHAH, LI) are all run, then a joint least-squares refinement of X and Y from the best of them; the solution
with the smallest RMS residual is kept. A pose's residual is the distance (mm) between the board centre as
measured and as predicted by the robot chain (X^-1 A_i Y), and the angle (deg) between the two orientations;
poses whose residual is far above the median are dropped and the solve repeated.

Plain functions and dataclasses (any thread); `run_procedure` moves the arm through the function it is given,
`move_through_executor`'s in the cell: each calibration pose a plan of the executor (`Executor.offer_move`),
checked as a pick's, approved, and checked again just before motion.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from core.config import CalibrationConfig, CellConfig
from core.errors import UserError
from core.files import read_text
from core.frame import Frame
from robot import kinematics
from robot.interfaces import Arm, Camera, DeviceError
from robot.planning import PickPlan, Refusal

if TYPE_CHECKING:
    from robot.executor import Executor

Mat4 = npt.NDArray[np.float64]
Mode = Literal["eye-to-hand", "eye-in-hand"]


# ---- the board -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Board:
    """A ChArUco board. Its frame (OpenCV's): origin at the chessboard's first corner, x along the squares'
    rows, y along the columns, z into the board (a camera facing the printed side looks along +z)."""

    squares: tuple[int, int] = (7, 5)
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    @classmethod
    def from_config(cls, c: CalibrationConfig) -> Board:
        if not hasattr(cv2.aruco, c.dictionary):
            raise UserError(f"calibration.dictionary: cv2.aruco has no {c.dictionary}")
        return cls(tuple(c.board_squares), c.square_m, c.marker_m, c.dictionary)  # type: ignore[arg-type]

    def cv(self) -> Any:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m, d)

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares[0] * self.square_m, self.squares[1] * self.square_m

    @property
    def centre(self) -> npt.NDArray[np.float64]:
        """The board's centre in its own frame, (3,)."""
        w, h = self.size_m
        return np.array([w / 2, h / 2, 0.0])

    def image(self, px_per_m: float) -> npt.NDArray[np.uint8]:
        """The board (no margin) as a grey image at `px_per_m`."""
        w, h = self.size_m
        return self.cv().generateImage((round(w * px_per_m), round(h * px_per_m)), marginSize=0)


def write_board(board: Board, path: str | Path, dpi: int = 300, margin_mm: float = 10.0) -> str:
    """A printable board at 100 % scale: a PNG (with its dpi recorded) or a one-page PDF of exactly the
    board's size plus `margin_mm` white on each side. Returns a one-line description."""
    p = Path(path)
    px_per_m = dpi / 0.0254
    img = board.image(px_per_m)
    margin = round(margin_mm / 1000 * px_per_m)
    page = cv2.copyMakeBorder(img, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
    w_mm, h_mm = (s * 1000 + 2 * margin_mm for s in board.size_m)
    if p.suffix.lower() == ".png":
        ok, png = cv2.imencode(".png", page)
        if not ok:
            raise UserError(f"{p}: could not encode the PNG")
        p.write_bytes(_png_with_dpi(png.tobytes(), dpi))
    elif p.suffix.lower() == ".pdf":
        p.write_bytes(_pdf_of_gray(page, w_mm, h_mm, _caption(board)))
    else:
        raise UserError(f"--out {p}: the board is written as .png or .pdf")
    return f"{p}: {_caption(board)}; page {w_mm:.0f} x {h_mm:.0f} mm at {dpi} dpi"


def _caption(board: Board) -> str:
    sx, sy = board.squares
    return (
        f"ChArUco {sx}x{sy} squares of {board.square_m * 1000:.1f} mm, markers "
        f"{board.marker_m * 1000:.1f} mm, {board.dictionary}; print at 100 % and measure a square"
    )


def _png_with_dpi(png: bytes, dpi: int) -> bytes:
    """The PNG with a pHYs chunk (pixels per metre) after its IHDR, so printers know its size."""
    ppm = round(dpi / 0.0254)
    body = b"pHYs" + ppm.to_bytes(4, "big") * 2 + b"\x01"
    chunk = (9).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")
    end_of_ihdr = 8 + 4 + 4 + 13 + 4
    return png[:end_of_ihdr] + chunk + png[end_of_ihdr:]


def _pdf_of_gray(img: npt.NDArray[np.uint8], w_mm: float, h_mm: float, caption: str) -> bytes:
    """A one-page PDF of exactly w_mm x h_mm holding the grey image over the whole page, with a caption in
    the bottom margin (Helvetica, one of the PDF standard fonts, so nothing is embedded)."""
    pt = 72 / 25.4
    w, h = w_mm * pt, h_mm * pt
    data = zlib.compress(np.ascontiguousarray(img).tobytes())
    text = caption.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")
    content = f"q {w:.3f} 0 0 {h:.3f} 0 0 cm /Im0 Do Q BT /F1 7 Tf 10 8 Td ({text}) Tj ET".encode()
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w:.3f} {h:.3f}] /Contents 4 0 R "
        "/Resources << /XObject << /Im0 5 0 R >> /Font << /F1 6 0 R >> >> >>".encode(),
        b"<< /Length %d >>\nstream\n" % len(content) + content + b"\nendstream",
        f"<< /Type /XObject /Subtype /Image /Width {img.shape[1]} /Height {img.shape[0]} /ColorSpace "
        f"/DeviceGray /BitsPerComponent 8 /Filter /FlateDecode /Length {len(data)} >>\nstream\n".encode()
        + data
        + b"\nendstream",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica >>",
    ]
    out = bytearray(b"%PDF-1.4\n")
    offsets = []
    for i, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += f"{i} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode()
    out += b"".join(f"{o:010d} 00000 n \n".encode() for o in offsets)
    out += f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R >>\nstartxref\n{xref}\n%%EOF\n".encode()
    return bytes(out)


# ---- detection -----------------------------------------------------------------------------------
@dataclass
class View:
    """The board seen in one image."""

    T_cam_board: Mat4
    corners: int
    """ChArUco corners used."""
    reprojection_px: float
    """RMS reprojection error of those corners."""
    image_points: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    """The corners found, pixels (N, 2) (what `draw_view` marks)."""


def camera_matrix(frame: Frame) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]:
    """K and the distortion coefficients (from `Frame.meta`, when the backend gave them) of a frame."""
    k = frame.intrinsics
    mat = np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
    coeffs = frame.meta.get("distortion_coeffs")
    model = frame.meta.get("distortion_model", "brown_conrady")
    if coeffs and model in ("brown_conrady", "BROWN_CONRADY") and any(coeffs):
        return mat, np.asarray(coeffs, dtype=np.float64)
    return mat, None


def detect(
    rgb: npt.NDArray[np.uint8],
    board: Board,
    mat: npt.NDArray[np.float64],
    dist: npt.NDArray[np.float64] | None,
    min_corners: int = 8,
) -> View | None:
    """The board's pose in the camera (ChArUco corners, then solvePnP IPPE refined by LM), or None when
    fewer than `min_corners` corners are found."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    cv_board = board.cv()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(cv_board).detectBoard(gray)
    if corners is None or ids is None or len(ids) < min_corners:
        return None
    # OpenCV 5 returns the corners as (N, 2), 4.x as (N, 1, 2): one shape for both.
    obj, img = cv_board.matchImagePoints(corners.reshape(-1, 1, 2), ids.reshape(-1, 1))
    obj, img = obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, mat, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, mat, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, mat, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return View(t, len(ids), rms, img)


def detect_in(frame: Frame, board: Board, min_corners: int = 8) -> View | None:
    """`detect` on a frame's colour image with its own intrinsics and distortion."""
    return detect(frame.color, board, *camera_matrix(frame), min_corners)


def draw_view(
    rgb: npt.NDArray[np.uint8],
    view: View | None,
    board: Board,
    mat: npt.NDArray[np.float64],
    dist: npt.NDArray[np.float64] | None,
    caption: str = "",
) -> npt.NDArray[np.uint8]:
    """A copy of `rgb` with the board as detected drawn over it: each corner found (green), the board's
    axes at its origin (x red, y green, z blue; z points into the board), and a caption (with "board not
    found" when `view` is None). What the Calibrate tab shows live."""
    out = np.ascontiguousarray(rgb.copy())
    if view is not None:
        for u, v in view.image_points:
            cv2.circle(out, (round(u), round(v)), 4, (40, 220, 60), 2, cv2.LINE_AA)
        rvec = cv2.Rodrigues(view.T_cam_board[:3, :3])[0]
        cv2.drawFrameAxes(out, mat, dist, rvec, view.T_cam_board[:3, 3], board.square_m * 2, 3)
        text = f"{view.corners} corners, {view.reprojection_px:.2f} px"
    else:
        text = "board not found"
    for line, y in ((text, 28), (caption, 56)):
        if line:
            cv2.putText(out, line, (12, y), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 5, cv2.LINE_AA)
            cv2.putText(out, line, (12, y), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return out


# ---- solving -------------------------------------------------------------------------------------
HAND_EYE = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
ROBOT_WORLD = ("SHAH", "LI")


@dataclass
class Solution:
    """X and Y of `A_i Y = X B_i` (see the module docstring), with per-pose residuals."""

    solver: str
    X: Mat4  # noqa: N815
    Y: Mat4  # noqa: N815
    residual_mm: npt.NDArray[np.float64]
    residual_deg: npt.NDArray[np.float64]

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residual_mm**2)))

    @property
    def rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.residual_deg**2)))


@dataclass
class Calibration:
    """The kept solution, what the others gave, and which poses were used."""

    mode: Mode
    best: Solution
    solvers: dict[str, tuple[float, float]]
    """Every solver's RMS residual (mm, deg) on the poses used."""
    used: list[int]
    """Indices (into the poses given) of the poses used."""
    dropped: list[int] = field(default_factory=list)
    """Poses dropped as outliers."""


def _inv(t: Mat4) -> Mat4:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def _mat(r: npt.ArrayLike, t: npt.ArrayLike) -> Mat4:
    m = np.eye(4)
    m[:3, :3] = np.asarray(r, dtype=np.float64)
    m[:3, 3] = np.asarray(t, dtype=np.float64).ravel()
    return m


def _orthonormal(r: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    u, _, vt = np.linalg.svd(r)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def residuals(
    a: Sequence[Mat4], b: Sequence[Mat4], x: Mat4, y: Mat4, centre: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Per pose: board centre distance (mm) and orientation angle (deg) between X^-1 A_i Y and B_i."""
    xi = _inv(x)
    mm, deg = [], []
    p = np.append(centre, 1.0)
    for ai, bi in zip(a, b, strict=True):
        pred = xi @ ai @ y
        mm.append(1000.0 * float(np.linalg.norm((pred @ p - bi @ p)[:3])))
        deg.append(math.degrees(Rotation.from_matrix(pred[:3, :3].T @ bi[:3, :3]).magnitude()))
    return np.array(mm), np.array(deg)


def _y_given_x(a: Sequence[Mat4], b: Sequence[Mat4], x: Mat4) -> Mat4:
    """The Y that best fits A_i Y = X B_i for a given X (mean of A_i^-1 X B_i)."""
    ys = [_inv(ai) @ x @ bi for ai, bi in zip(a, b, strict=True)]
    r = _orthonormal(np.mean([y[:3, :3] for y in ys], axis=0))
    return _mat(r, np.mean([y[:3, 3] for y in ys], axis=0))


def _opencv(method: str, a: Sequence[Mat4], b: Sequence[Mat4]) -> tuple[Mat4, Mat4]:
    if method in HAND_EYE:
        # calibrateHandEye solves G_i X B_i = const with G_i "gripper2base": here G_i = A_i^-1.
        g = [_inv(ai) for ai in a]
        r, t = cv2.calibrateHandEye(
            [gi[:3, :3] for gi in g],
            [gi[:3, 3:] for gi in g],
            [bi[:3, :3] for bi in b],
            [bi[:3, 3:] for bi in b],
            method=getattr(cv2, f"CALIB_HAND_EYE_{method}"),
        )
        x = _mat(r, t)
        return x, _y_given_x(a, b, x)
    # calibrateRobotWorldHandEye solves M_i X = Z N_i; A_i Y = X B_i gives A_i^-1 X = Y B_i^-1.
    ai_inv = [_inv(ai) for ai in a]
    bi_inv = [_inv(bi) for bi in b]
    rx, tx, ry, ty = cv2.calibrateRobotWorldHandEye(
        [m[:3, :3] for m in ai_inv],
        [m[:3, 3:] for m in ai_inv],
        [n[:3, :3] for n in bi_inv],
        [n[:3, 3:] for n in bi_inv],
        method=getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{method}"),
    )
    return _mat(rx, tx), _mat(ry, ty)


def _refine(a: Sequence[Mat4], b: Sequence[Mat4], x0: Mat4, y0: Mat4, board: Board) -> tuple[Mat4, Mat4]:
    """Least squares over X and Y of the board's four corners' and centre's positions (X^-1 A_i Y vs B_i)."""
    w, h = board.size_m
    pts = np.array([[0, 0, 0, 1], [w, 0, 0, 1], [0, h, 0, 1], [w, h, 0, 1], [w / 2, h / 2, 0, 1]], float).T

    def unpack(v: npt.NDArray[np.float64]) -> tuple[Mat4, Mat4]:
        return (
            _mat(Rotation.from_rotvec(v[0:3]).as_matrix(), v[3:6]),
            _mat(Rotation.from_rotvec(v[6:9]).as_matrix(), v[9:12]),
        )

    def fun(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        x, y = unpack(v)
        xi = _inv(x)
        return np.concatenate([((xi @ ai @ y - bi) @ pts)[:3].ravel() for ai, bi in zip(a, b, strict=True)])

    v0 = np.concatenate(
        [
            Rotation.from_matrix(x0[:3, :3]).as_rotvec(),
            x0[:3, 3],
            Rotation.from_matrix(y0[:3, :3]).as_rotvec(),
            y0[:3, 3],
        ]
    )
    sol = least_squares(fun, v0, method="lm")
    return unpack(sol.x)


def _solve_all(a: list[Mat4], b: list[Mat4], board: Board) -> list[Solution]:
    sols = []
    for method in HAND_EYE + ROBOT_WORLD:
        try:
            x, y = _opencv(method, a, b)
        except cv2.error:
            continue
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            continue
        mm, deg = residuals(a, b, x, y, board.centre)
        sols.append(Solution(method, x, y, mm, deg))
    if not sols:
        raise UserError("calibration: no solver found a solution (too few or too similar poses)")
    start = min(sols, key=lambda s: s.rms_mm)
    x, y = _refine(a, b, start.X, start.Y, board)
    mm, deg = residuals(a, b, x, y, board.centre)
    sols.append(Solution(f"LM from {start.solver}", x, y, mm, deg))
    return sols


def solve(
    mode: Mode,
    T_base_tool: Sequence[Mat4],  # noqa: N803
    T_cam_board: Sequence[Mat4],  # noqa: N803
    board: Board,
    outlier_factor: float = 3.0,
) -> Calibration:
    """Hand-eye calibration from matched robot poses and board views; X is T_base_camera (eye-to-hand) or
    T_tool_camera (eye-in-hand). Raises UserError with fewer than 3 poses or when nothing solves."""
    if len(T_base_tool) != len(T_cam_board):
        raise ValueError("one board view per robot pose")
    if len(T_base_tool) < 3:
        raise UserError(f"calibration: {len(T_base_tool)} usable poses; the solvers need at least 3")
    a_all = [
        np.asarray(t, float) if mode == "eye-to-hand" else _inv(np.asarray(t, float)) for t in T_base_tool
    ]
    b_all = [np.asarray(t, float) for t in T_cam_board]
    used = list(range(len(a_all)))
    dropped: list[int] = []
    for _ in range(3):
        sols = _solve_all([a_all[i] for i in used], [b_all[i] for i in used], board)
        best = min(sols, key=lambda s: s.rms_mm)
        lim_mm = max(outlier_factor * float(np.median(best.residual_mm)), 1.0)
        lim_deg = max(outlier_factor * float(np.median(best.residual_deg)), 0.2)
        bad = [
            i
            for i, mm, deg in zip(used, best.residual_mm, best.residual_deg, strict=True)
            if mm > lim_mm or deg > lim_deg
        ]
        if not bad or len(used) - len(bad) < max(3, len(used) // 2):
            break
        dropped += bad
        used = [i for i in used if i not in bad]
    return Calibration(mode, best, {s.solver: (s.rms_mm, s.rms_deg) for s in sols}, used, sorted(dropped))


def pose_error(estimate: Mat4, truth: Mat4) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) between two poses."""
    d = _inv(truth) @ estimate
    return 1000.0 * float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3])), math.degrees(
        Rotation.from_matrix(d[:3, :3]).magnitude()
    )


# ---- poses ---------------------------------------------------------------------------------------
def _look(
    z: npt.NDArray[np.float64], x_hint: npt.NDArray[np.float64], roll_rad: float
) -> npt.NDArray[np.float64]:
    """A rotation with z axis `z` and x axis `x_hint` made normal to z, turned by `roll_rad` about z."""
    z = z / np.linalg.norm(z)
    x = x_hint - np.dot(x_hint, z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    r = np.column_stack([x, np.cross(z, x), z])
    return r @ Rotation.from_rotvec([0.0, 0.0, roll_rad]).as_matrix()


def spread_directions(n: int, cone_deg: float, roll_deg: float) -> list[tuple[float, float, float]]:
    """n (tilt, azimuth, roll) triples, radians: tilts up to `cone_deg` spread by area (a Fibonacci cap),
    azimuths by the golden angle, rolls over +-`roll_deg` in a low-discrepancy order, so that consecutive and
    all pairs of poses differ in rotation about non-parallel axes."""
    golden = math.pi * (3.0 - math.sqrt(5.0))
    cap = 1.0 - math.cos(math.radians(cone_deg))
    out = []
    for i in range(n):
        tilt = math.acos(1.0 - cap * (i + 0.5) / n)
        roll = math.radians(roll_deg) * (2.0 * ((i * 0.7548776662) % 1.0) - 1.0)
        out.append((tilt, (i * golden) % (2 * math.pi), roll))
    return out


def T_tool_board_nominal(cfg: CalibrationConfig, board: Board) -> Mat4:  # noqa: N802
    """Eye-to-hand: the board's pose in the tool frame as `calibration.board_in_tool` describes it (axes
    along the tool's, printed face toward -z of the tool), 4x4."""
    return _mat(np.eye(3), np.asarray(cfg.board_in_tool, float) - board.centre)


def generate_poses(
    cfg: CalibrationConfig,
    board: Board,
    T_base_camera: Mat4,  # noqa: N803
    T_tool_board: Mat4,  # noqa: N803
    reachable: Callable[[Mat4], bool],
) -> list[Mat4]:
    """Eye-to-hand: `cfg.poses` tool poses T_base_tool that show the board's centre to the camera at
    `distance_m` along its line of sight, the board's normal within `cone_deg` of the line of sight, turned
    by up to +-`roll_deg` about it (spread as `spread_directions`); candidates `reachable` refuses are
    skipped. `T_base_camera` and `T_tool_board` may be rough (a tape measure's)."""
    cam = np.asarray(T_base_camera, float)
    centre = cam[:3, 3] + cfg.distance_m * cam[:3, 2]
    poses: list[Mat4] = []
    for tilt, azimuth, roll in spread_directions(4 * cfg.poses, cfg.cone_deg, cfg.roll_deg):
        # The board's z (into the board) leaves the camera's line of sight by `tilt`, toward `azimuth`.
        axis = cam[:3, :3] @ np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
        r = _look(Rotation.from_rotvec(axis * tilt).apply(cam[:3, 2]), cam[:3, 0], roll)
        tool = _mat(r, centre - r @ board.centre) @ _inv(np.asarray(T_tool_board, float))
        if reachable(tool):
            poses.append(tool)
        if len(poses) == cfg.poses:
            break
    return poses


def generate_poses_eye_in_hand(
    cfg: CalibrationConfig,
    T_base_floor: Mat4,  # noqa: N803
    T_tool_camera: Mat4,  # noqa: N803
    reachable: Callable[[Mat4], bool],
) -> list[Mat4]:
    """Eye-in-hand: `cfg.poses` tool poses T_base_tool that put the wrist camera `distance_m` from the
    board's centre, taken to lie at the origin of `T_base_floor` (the bin floor's centre, z up: T_base_world),
    its line of sight on that centre and within `cone_deg` of straight down, turned by up to +-`roll_deg`
    about it (spread as `spread_directions`; the image's x along the floor's x before the turn); candidates
    `reachable` refuses are skipped. `T_tool_camera` may be rough (a tape measure's), and so may the
    board's place on the floor."""
    floor = np.asarray(T_base_floor, float)
    centre, down = floor[:3, 3], -floor[:3, 2]
    poses: list[Mat4] = []
    for tilt, azimuth, roll in spread_directions(4 * cfg.poses, cfg.cone_deg, cfg.roll_deg):
        # The line of sight leaves straight down by `tilt`, toward `azimuth` about the floor's z.
        axis = floor[:3, :3] @ np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
        sight = Rotation.from_rotvec(axis * tilt).apply(down)
        r = _look(sight, floor[:3, 0], roll)
        tool = _mat(r, centre - cfg.distance_m * sight) @ _inv(np.asarray(T_tool_camera, float))
        if reachable(tool):
            poses.append(tool)
        if len(poses) == cfg.poses:
            break
    return poses


MAX_TAUGHT_POSES = 100
MAX_POSES_FILE_BYTES = 1024 * 1024
MAX_TAUGHT_REACH_M = 3.0
"""A taught coordinate beyond this is not a UR5e's (0.85 m reach): millimetres, not metres."""


def load_taught_poses(path: str | Path, tool_offset_m: float) -> list[Mat4]:
    """The poses an integrator taught, from a JSON file holding a list of 3 to `MAX_TAUGHT_POSES` TCP poses
    in the robot base frame, each `[x, y, z, rx, ry, rz]` (metres and a rotation vector in radians, as the
    pendant and ur_rtde's `getActualTCPPose()` give it) or `{"q": [six joint angles]}` (radians, the TCP
    from `robot.kinematics.forward` with the tool `tool_offset_m` along the flange's z, as
    `robot.tool_offset_m` describes it); 4x4 T_base_tool each, in the file's order. Raises UserError (one
    line naming the entry and what is wrong). Any thread."""
    p = Path(path)
    text = read_text(p, MAX_POSES_FILE_BYTES, UserError, "poses file")
    try:
        data = json.loads(text)
    except ValueError as e:  # JSONDecodeError, or an integer of more digits than Python converts
        raise UserError(f"{p}: not valid JSON: {e}") from None
    except RecursionError:
        raise UserError(f"{p}: not valid JSON: nested too deeply") from None
    if not isinstance(data, list):
        raise UserError(
            f'{p}: expected a JSON list of poses, each [x, y, z, rx, ry, rz] or {{"q": [6 joints]}}, '
            f"got {type(data).__name__}"
        )
    if not 3 <= len(data) <= MAX_TAUGHT_POSES:
        raise UserError(
            f"{p}: {len(data)} poses; calibration takes 3 (the solvers' minimum) to {MAX_TAUGHT_POSES}"
        )
    tool = kinematics.tool_matrix(tool_offset_m)
    out = []
    for i, entry in enumerate(data, start=1):
        where = f"{p}: pose {i}"
        if isinstance(entry, dict):
            if set(entry) != {"q"}:
                raise UserError(f'{where}: expected {{"q": [6 joints]}}, got the keys {sorted(entry)}')
            q = _numbers(entry["q"], 6, f'{where}: "q"', "6 joint angles (radians)")
            j = int(np.argmax(np.abs(q)))
            if abs(q[j]) > kinematics.JOINT_LIMIT:
                raise UserError(f"{where}: joint {j + 1} = {q[j]:g} is beyond +-2 pi (radians, not degrees)")
            out.append(kinematics.forward(q, tool))
            continue
        v = _numbers(entry, 6, where, "[x, y, z, rx, ry, rz] (metres, rotation vector in radians)")
        j = int(np.argmax(np.abs(v[:3])))
        if abs(v[j]) > MAX_TAUGHT_REACH_M:
            raise UserError(
                f"{where}: {'xyz'[j]} = {v[j]:g} is beyond {MAX_TAUGHT_REACH_M:g} m (metres, not millimetres)"
            )
        if (angle := float(np.linalg.norm(v[3:]))) > 2 * math.pi:
            raise UserError(
                f"{where}: the rotation vector's angle {angle:g} is beyond 2 pi (radians, not degrees)"
            )
        out.append(kinematics.pose_to_matrix(v))
    return out


def _numbers(value: Any, n: int, where: str, what: str) -> npt.NDArray[np.float64]:
    """`value` as n finite numbers, else UserError: "<where>: expected <what>, ..."."""
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, list) else type(value).__name__
        raise UserError(f"{where}: expected {what}, got {got}")
    out = []
    for k, x in enumerate(value, start=1):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise UserError(f"{where}: value {k} is not a number ({json.dumps(x)[:40]})")
        try:
            out.append(float(x))
        except OverflowError:  # a JSON integer too large for a float
            out.append(math.inf)
        if not math.isfinite(out[-1]):
            raise UserError(f"{where}: value {k} is not finite ({str(x)[:40]})")
    return np.array(out)


def median_rotation_between_deg(poses: Sequence[Mat4]) -> float:
    """The median rotation angle between every pair of poses, degrees (cameras.md: aim for 30 or more)."""
    rots = [Rotation.from_matrix(np.asarray(p)[:3, :3]) for p in poses]
    return float(
        np.median(
            [math.degrees((r1.inv() * r2).magnitude()) for i, r1 in enumerate(rots) for r2 in rots[i + 1 :]]
        )
    )


# ---- the procedure -------------------------------------------------------------------------------
MoveFn = Callable[[Mat4, str], str]
"""Brings the TCP to a base-frame pose (the label names the move: "calibration pose 3 of 15"); returns ""
once it is there, or why it was not moved there (its plan was refused: the pose is skipped). Raises
DeviceError when the arm failed (a fault, a stop), UserError when a person did not approve."""


def move_through_executor(
    executor: Executor,
    approve: Callable[[PickPlan], bool | None],
    who: str | Callable[[], str],
    timeout_s: float = 120.0,
) -> MoveFn:
    """Calibration moves as the executor's plans (`Executor.offer_move`: reachable, joint limits, above the
    walls, the controller's safety limits and IK, checked when offered and again just before motion); each
    is executed only when `approve(plan)` says yes, in `who`'s name (a name, or a function giving the name
    of whoever approved). `approve` returning None means that the plan's approval expired undecided: the
    move is offered again."""

    def name() -> str:
        return who if isinstance(who, str) else who()

    def move(T_base_tool: Mat4, label: str) -> str:  # noqa: N803
        while True:
            plan = executor.offer_move(kinematics.matrix_to_pose(np.asarray(T_base_tool, float)), label)
            if isinstance(plan, Refusal):
                return plan.reason
            decision = approve(plan)
            if decision is None:
                continue
            if not decision:
                executor.reject(plan.id, name())
                raise UserError(f"calibration stopped: {label} was not approved")
            d = executor.approve(plan.id, name())
            if d.accepted:
                break
            if not d.reason.startswith("expired"):
                return f"approval refused: {d.reason}"
        if not executor.wait_idle(timeout_s):
            executor.stop(name())
            raise DeviceError(f"{label}: the move did not end within {timeout_s:g} s")
        out = executor.status().last_outcome
        reason = out.reason if out is not None and out.plan_id == plan.id else executor.state
        if executor.state == "done":
            return ""
        if executor.state == "failed":  # refused at execution: nothing moved
            return reason
        raise DeviceError(f"{label}: {executor.state}: {reason}")

    return move


ViewFn = Callable[[int, Frame, "View | None", "Calibration | None"], None]
"""Told of each visited pose (its index), its frame, the board found in it (None: not found) and the
solution from the views so far (None before three)."""


@dataclass
class Run:
    """What the procedure saw and solved."""

    calibration: Calibration
    T_base_tool: list[Mat4]
    views: list[View]
    skipped: list[int]
    """Indices of the poses given where the board was not found."""
    refused: list[tuple[int, str]]
    """Indices of the poses not visited, with why (their plan was refused)."""
    seconds: float


def run_procedure(
    arm: Arm,
    camera: Camera,
    cfg: CalibrationConfig,
    poses: Sequence[Mat4],
    move: MoveFn,
    max_frame_age_s: float,
    on_view: ViewFn | None = None,
) -> Run:
    """Visit each pose (through `move`), take a frame received after the arm arrived and at most
    `max_frame_age_s` old, find the board, record the arm's actual TCP pose, then `solve`. A pose whose move
    is refused is skipped (`Run.refused`). `on_view` hears of each pose's frame and the solution so far.
    Caller's thread."""
    t0 = time.monotonic()
    board = Board.from_config(cfg)
    a: list[Mat4] = []
    views: list[View] = []
    skipped: list[int] = []
    refused: list[tuple[int, str]] = []
    for i, target in enumerate(poses):
        why = move(target, f"calibration pose {i + 1} of {len(poses)}")
        if why:
            refused.append((i, why))
            continue
        arrived = time.monotonic()
        frame = camera.capture()
        received = float(frame.meta.get("received_monotonic", -math.inf))
        if not arrived <= received <= time.monotonic() or time.monotonic() - received > max_frame_age_s:
            raise UserError(
                f"calibration pose {i + 1}: the camera's frame is not fresh (received {received})"
            )
        view = detect_in(frame, board, cfg.min_corners)
        if view is None:
            skipped.append(i)
        else:
            a.append(kinematics.pose_to_matrix(arm.state().tcp_pose))
            views.append(view)
        if on_view is not None:
            so_far = None
            if view is not None and len(a) >= 3:
                with contextlib.suppress(UserError):
                    so_far = solve(cfg.mode, a, [v.T_cam_board for v in views], board, cfg.outlier_factor)
            on_view(i, frame, view, so_far)
    if len(a) < 3:
        raise UserError(
            f"calibration: the board was seen from {len(a)} poses only ({len(refused)} moves refused, "
            f"{len(skipped)} views without the board); the first refusal: {refused[0][1] if refused else '-'}"
        )
    calib = solve(cfg.mode, a, [v.T_cam_board for v in views], board, cfg.outlier_factor)
    return Run(calib, a, views, skipped, refused, time.monotonic() - t0)


def home_pose(cfg: CellConfig) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The TCP pose (base frame, (6,)) and the joints of `robot.home_q`: where a procedure ends."""
    q = np.asarray(cfg.robot.home_q, float)
    tcp = kinematics.forward(q, kinematics.tool_matrix(cfg.robot.tool_offset_m))
    return kinematics.matrix_to_pose(tcp), q


def _reachable_from_home(cfg: CellConfig, arm: Arm) -> Callable[[Mat4], bool]:
    """Whether the planner accepts a move of the TCP to a base-frame pose from the home joints
    (`robot.planning.plan_move`: reach, joint limits, the TCP above `calibration.min_tcp_z_m` at the target
    and along the path) and the arm's safety limits allow it."""
    from robot.planning import plan_move

    home = np.asarray(cfg.robot.home_q, float)

    def reachable(tool: Mat4) -> bool:
        pose = kinematics.matrix_to_pose(tool)
        plan = plan_move(pose, "candidate", 0, cfg, home, lambda: 0.0)
        return not isinstance(plan, Refusal) and arm.is_pose_within_safety_limits(pose)

    return reachable


def plan_poses(cfg: CellConfig, arm: Arm, rough_T_base_camera: Mat4) -> list[Mat4]:  # noqa: N803
    """Eye-to-hand: `generate_poses` aimed with a rough camera pose, keeping those that the planner
    accepts from the home joints (`robot.planning.plan_move`) and the arm's safety limits allow. Raises
    UserError with fewer than 3."""
    board = Board.from_config(cfg.calibration)
    poses = generate_poses(
        cfg.calibration,
        board,
        np.asarray(rough_T_base_camera, float),
        T_tool_board_nominal(cfg.calibration, board),
        _reachable_from_home(cfg, arm),
    )
    if len(poses) < 3:
        raise UserError(f"calibrate: only {len(poses)} reachable poses in the cone; check calibration.*")
    return poses


def plan_poses_eye_in_hand(cfg: CellConfig, arm: Arm, rough_T_tool_camera: Mat4) -> list[Mat4]:  # noqa: N803
    """Eye-in-hand: `generate_poses_eye_in_hand` aimed at the board lying at the centre of the bin floor
    (the world's origin, `robot.base_in_world`) with a rough wrist camera mount, keeping the poses that
    the planner accepts from the home joints and the arm's safety limits allow (as `plan_poses`). Raises
    UserError with fewer than 3."""
    poses = generate_poses_eye_in_hand(
        cfg.calibration,
        _inv(cfg.robot.T_world_base()),
        np.asarray(rough_T_tool_camera, float),
        _reachable_from_home(cfg, arm),
    )
    if len(poses) < 3:
        raise UserError(
            f"calibrate: only {len(poses)} reachable poses look at the bin floor's centre; check "
            "calibration.* (distance_m, cone_deg, min_tcp_z_m) and camera.T_tool_camera"
        )
    return poses


def result_doc(run: Run, poses: Sequence[Mat4], truth: Mat4 | None = None) -> dict[str, Any]:
    """The procedure's result as plain data (`seg2grasp calibrate --json`'s object, the Calibrate tab's
    table): the camera pose in the base frame ("T_base_camera"; eye-in-hand: its pose in the tool frame,
    "T_tool_camera", with "T_base_camera" null, as a wrist camera has none, and the board's pose found on
    the way, "T_base_board"), residuals overall and per pose used, the solvers compared, and with `truth`
    (the simulator's true X: T_base_camera, eye-in-hand T_tool_camera) the error against it."""
    best = run.calibration.best
    used = run.calibration.used

    def rows(m: Mat4) -> list[list[float]]:
        return [[round(float(v), 6) for v in row] for row in m]

    doc: dict[str, Any] = (
        {"T_base_camera": rows(best.X)}
        if run.calibration.mode == "eye-to-hand"
        else {"T_tool_camera": rows(best.X), "T_base_camera": None, "T_base_board": rows(best.Y)}
    )
    doc |= {
        "residual_mm": round(best.rms_mm, 3),
        "residual_deg": round(best.rms_deg, 4),
        "poses_used": len(used),
        "poses_dropped": len(run.calibration.dropped),
        "poses_without_board": len(run.skipped),
        "poses_refused": [{"pose": i + 1, "reason": why} for i, why in run.refused],
        "solver": best.solver,
        "solvers": {
            k: {"mm": round(mm, 3), "deg": round(deg, 4)} for k, (mm, deg) in run.calibration.solvers.items()
        },
        "per_pose": [
            {"pose": i + 1, "mm": round(float(mm), 3), "deg": round(float(deg), 4)}
            for i, mm, deg in zip(used, best.residual_mm, best.residual_deg, strict=True)
        ],
        "dropped": [i + 1 for i in run.calibration.dropped],
        "median_rotation_between_poses_deg": round(median_rotation_between_deg(poses), 1),
        "seconds": round(run.seconds, 1),
    }
    if truth is not None:
        err_mm, err_deg = pose_error(best.X, truth)
        doc["error_vs_truth_mm"] = round(err_mm, 3)
        doc["error_vs_truth_deg"] = round(err_deg, 4)
    return doc
