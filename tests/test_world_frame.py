"""Teaching the world frame (robot.world_frame, `seg2grasp calibrate world`) and writing a taught transform
into a cell file (core.config.write_matrix): round trips through noisy measurements, the refusals of
measurements that cannot be a bin floor, the writer keeping the rest of the file, and the command."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.cli import main
from core.config import load_config, render_default_toml, write_matrix
from core.errors import UserError
from robot.world_frame import from_floor_and_corners, from_touched_points

L, W = 0.58, 0.38
"""The simulated cell's bin floor, metres (the default workspace box)."""
CORNERS_WORLD = np.array(
    [[-L / 2, -W / 2, 0.0], [L / 2, -W / 2, 0.0], [L / 2, W / 2, 0.0], [-L / 2, W / 2, 0.0]]
)
"""The floor's corners in the world, counter-clockwise seen from above: p1, p2, p3 of the touch procedure
are the first three; c1, c2 of the click procedure the first and the third."""


def random_t_world_base(rng: np.random.Generator) -> np.ndarray:
    """A base beside the bin turned by tens of degrees about z and tilted by up to 3 deg."""
    yaw = rng.choice([-1.0, 1.0]) * rng.uniform(10.0, 80.0)
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("zyx", [yaw, *rng.uniform(-3.0, 3.0, 2)], degrees=True).as_matrix()
    t[:3, 3] = [rng.uniform(-0.3, 0.3), rng.uniform(-0.7, -0.4), rng.uniform(-0.1, 0.1)]
    return t


def to_base(t_world_base: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    t_bw = np.linalg.inv(t_world_base)
    return points_world @ t_bw[:3, :3].T + t_bw[:3, 3]


def errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """The world origin's error (mm, in the base frame), the rotation's (deg), and the largest error of a
    floor corner's world coordinates (mm) when the estimate maps the true corners."""
    e_bw, t_bw = np.linalg.inv(estimate), np.linalg.inv(truth)
    origin_mm = 1000.0 * float(np.linalg.norm(e_bw[:3, 3] - t_bw[:3, 3]))
    deg = float(np.degrees(Rotation.from_matrix(estimate[:3, :3] @ truth[:3, :3].T).magnitude()))
    base = to_base(truth, CORNERS_WORLD)
    mapped = base @ estimate[:3, :3].T + estimate[:3, 3]
    corner_mm = 1000.0 * float(np.linalg.norm(mapped - CORNERS_WORLD, axis=1).max())
    return origin_mm, deg, corner_mm


def test_touched_points_without_noise_give_the_pose_exactly_and_the_documented_axes():
    truth = random_t_world_base(np.random.default_rng(1))
    p = to_base(truth, CORNERS_WORLD)
    world = from_touched_points(p[0], p[1], p[2])
    np.testing.assert_allclose(world.T_world_base, truth, atol=1e-12)
    r = world.report
    assert (r["floor_length_mm"], r["floor_width_mm"], r["corner_error_deg"]) == (580.0, 380.0, 0.0)
    tilt = np.degrees(np.arccos(truth[2, 2]))  # the base's z against the world's (= the floor's normal)
    assert world.report["tilt_deg"] == pytest.approx(tilt, abs=1e-3) and 0.0 < tilt < 4.3


TRIALS = 400
"""Random base poses per round trip (numpy only: well under a second)."""


def assert_recovered(errs: list[tuple[float, float, float]]) -> None:
    """Median and worst of (origin mm, rotation deg, floor corner mm) over the trials, against the bounds
    that docs/cameras.md states for half a millimetre of noise."""
    median, worst = np.median(errs, axis=0), np.max(errs, axis=0)
    assert median[0] < 0.8 and median[1] < 0.2 and median[2] < 1.5, median
    assert worst[0] < 2.0 and worst[1] < 0.5 and worst[2] < 3.5, worst


def test_touched_points_with_half_a_millimetre_of_noise_recover_the_pose():
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(TRIALS):
        truth = random_t_world_base(rng)
        p = to_base(truth, CORNERS_WORLD[:3]) + rng.normal(0.0, 0.0005, (3, 3))
        world = from_touched_points(*p)
        errs.append(errors(world.T_world_base, truth))
        assert abs(world.report["corner_error_deg"]) < 0.5
        assert world.report["floor_length_mm"] == pytest.approx(580.0, abs=3.0)
    assert_recovered(errs)


def test_floor_plane_and_two_clicked_corners_recover_the_pose():
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(TRIALS):
        truth = random_t_world_base(rng)
        t_bw = np.linalg.inv(truth)
        # RANSAC's plane: a point on the floor and a normal 0.05 deg off, of either sign
        point = to_base(truth, np.array([[rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), 0.0]]))[0]
        off = Rotation.from_rotvec(rng.normal(0.0, np.radians(0.05), 3)).as_matrix()
        normal = rng.choice([-1.0, 1.0]) * off @ t_bw[:3, 2]
        clicks = to_base(truth, CORNERS_WORLD[[0, 2]]) + rng.normal(0.0, 0.0005, (2, 3))
        clicks += t_bw[:3, 2] * rng.uniform(-0.005, 0.005, (2, 1))  # a click a few mm above or below
        world = from_floor_and_corners(point, normal, clicks[0], clicks[1], L, W)
        errs.append(errors(world.T_world_base, truth))
        assert abs(world.report["diagonal_error_mm"]) < 3.0
        assert abs(world.report["c1_off_floor_mm"]) < 7.0
    assert_recovered(errs)


def test_the_clicked_corners_define_x_along_the_length_and_y_across():
    truth = random_t_world_base(np.random.default_rng(7))
    c = to_base(truth, CORNERS_WORLD)
    t_bw = np.linalg.inv(truth)
    world = from_floor_and_corners(c[1], -t_bw[:3, 2], c[0], c[2], L, W)
    np.testing.assert_allclose(world.T_world_base, truth, atol=1e-12)
    mapped = c @ world.T_world_base[:3, :3].T + world.T_world_base[:3, 3]
    np.testing.assert_allclose(mapped, CORNERS_WORLD, atol=1e-12)
    # the other diagonal's corners, in that order, give the same floor turned by 90 deg (length along y)
    turned = from_floor_and_corners(c[1], t_bw[:3, 2], c[1], c[3], W, L)
    yaw = Rotation.from_matrix(turned.T_world_base[:3, :3] @ truth[:3, :3].T).as_rotvec()
    np.testing.assert_allclose(yaw, [0.0, 0.0, -np.pi / 2], atol=1e-9)


def test_a_ceiling_mounted_arm_gives_its_up():
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # base z points down
    truth[:3, 3] = [0.0, 0.1, 1.2]
    p = to_base(truth, CORNERS_WORLD)
    with pytest.raises(UserError, match="faces down"):
        from_touched_points(p[0], p[1], p[2])
    np.testing.assert_allclose(
        from_touched_points(p[0], p[1], p[2], up=(0, 0, -1)).T_world_base, truth, atol=1e-12
    )


def base_corners() -> np.ndarray:
    return to_base(random_t_world_base(np.random.default_rng(3)), CORNERS_WORLD)


@pytest.mark.parametrize(
    ("which", "message"),
    [
        ("coincident", "p1 and p2 are 3.0 mm apart"),
        ("collinear", "lie on one line"),
        ("adjacent", "the corner at p2 is 33.2 deg, not 90"),
        ("skewed", "the corner at p2 is 85.0 deg, not 90"),
        ("clockwise", "turn clockwise seen from above"),
        ("millimetres", "give metres (a pendant shows millimetres"),
        ("wall", "from level"),
        ("not a number", "finite numbers"),
        ("two numbers", "expected three numbers"),
    ],
)
def test_touched_points_that_cannot_be_a_floor_are_refused_with_one_line(which, message):
    c = base_corners()
    p1, p2, p3 = c[0], c[1], c[2]
    length, width = (p2 - p1) / L, (p3 - p2) / W  # the floor's unit axes in the base frame
    up = np.cross(length, width)
    cases = {
        "coincident": (p1, p1 + 0.003 * length, p3),
        "collinear": (p1, p2, p1 + 1.5 * (p2 - p1) + 0.02 * width),
        "adjacent": (p1, p2, c[3]),  # p3 touched at p1's neighbour, not the opposite corner
        "skewed": (p1, p2, p2 + W * (np.cos(np.radians(5)) * width - np.sin(np.radians(5)) * length)),
        "clockwise": (p1, p2, p2 - W * width),
        "millimetres": (p1 * 1000, p2 * 1000, p3 * 1000),
        "wall": (p1, p2, p2 + W * (0.7 * up + 0.3 * width)),  # a wall leaning 23 deg: 67 deg from level
        "not a number": (p1, p2, [np.nan, 0.0, 0.0]),
        "two numbers": (p1, p2, p3[:2]),
    }
    with pytest.raises(UserError, match=message.replace("(", r"\(")) as e:
        from_touched_points(*cases[which])
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    ("which", "message"),
    [
        ("rim", "c2 is 120 mm above the floor plane"),
        ("same corner twice", "c1 and c2 are 0 mm apart on the floor"),
        (
            "neighbouring corners",
            "c1 and c2 are 580 mm apart on the floor, but a 580 x 380 mm floor's diagonal",
        ),
        ("wall plane", "from level"),
        ("zero normal", "normal must not be zero"),
        ("size in mm", "the floor's length 580 m: give metres"),
    ],
)
def test_clicked_corners_that_cannot_be_a_floor_are_refused_with_one_line(which, message):
    truth = random_t_world_base(np.random.default_rng(4))
    c, z = to_base(truth, CORNERS_WORLD), np.linalg.inv(truth)[:3, 2]
    x = np.linalg.inv(truth)[:3, 0]
    cases = {
        "rim": (c[0], z, c[0], c[2] + 0.12 * z, L, W),
        "same corner twice": (c[0], z, c[0], c[0], L, W),
        "neighbouring corners": (c[0], z, c[0], c[1], L, W),
        "wall plane": (c[0], x, c[0], c[2], L, W),
        "zero normal": (c[0], [0, 0, 0], c[0], c[2], L, W),
        "size in mm": (c[0], z, c[0], c[2], 580.0, 380.0),
    }
    with pytest.raises(UserError, match=message) as e:
        from_floor_and_corners(*cases[which])
    assert "\n" not in str(e.value)


CELL = """# my cell: taught on 2026-12-20
[workspace]
min = [-0.29, -0.19, -0.01]  # the bin's inside
max = [0.29, 0.19, 0.3]

[robot]
# where the base stands
base_in_world = [
    [1, 0, 0, 0.0],  # a value over several lines, with a comment
    [0, 1, 0, -0.5],
    [0, 0, 1, 0.0],
    [0, 0, 0, 1],
]
host = "10.0.0.2"  # the controller [not a table]

[camera]
height_m = 0.6

[[vocabulary.categories]]
name = "box"
prompts = ["a box [carton]"]
place = [0.4, 0.0, 0.2]
"""


def test_write_matrix_replaces_only_that_value_and_reads_back(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text(CELL)
    before = tomllib.loads(CELL)
    t = random_t_world_base(np.random.default_rng(5))
    rows = write_matrix(path, "robot", "base_in_world", t)
    text = path.read_text()
    for line in (
        "# my cell: taught on 2026-12-20",
        "# where the base stands",
        'host = "10.0.0.2"  # the controller',
        "min = [-0.29, -0.19, -0.01]  # the bin's inside",
        'prompts = ["a box [carton]"]',
    ):
        assert line in text
    assert "with a comment" not in text  # the old value's lines went with it
    after = tomllib.loads(text)
    assert after["robot"].pop("base_in_world") == rows
    before["robot"].pop("base_in_world")
    assert after == before
    cfg = load_config(path)
    np.testing.assert_allclose(cfg.robot.T_world_base(), t, atol=1e-6)
    assert cfg.robot.host == "10.0.0.2" and cfg.camera.height_m == 0.6
    assert cfg.vocabulary.categories[0].name == "box"
    # a key the table lacks goes below its header; a table the file lacks is added
    write_matrix(path, "camera", "T_base_camera", np.linalg.inv(t))
    assert "[camera]\nT_base_camera = [\n" in path.read_text()
    np.testing.assert_allclose(load_config(path).camera.T_base_camera, np.linalg.inv(t), atol=1e-6)
    bare = tmp_path / "bare.toml"
    bare.write_text("# nothing set\n")
    write_matrix(bare, "robot", "base_in_world", t)
    assert bare.read_text().startswith("# nothing set\n\n[robot]\nbase_in_world = [\n")
    np.testing.assert_allclose(load_config(bare).robot.T_world_base(), t, atol=1e-6)


def test_write_matrix_leaves_a_file_it_cannot_edit_safely_as_it_was(tmp_path):
    path = tmp_path / "cell.toml"
    dotted = 'robot.host = "10.0.0.2"\n'  # [robot] written as dotted keys: a new [robot] table would clash
    path.write_text(dotted)
    with pytest.raises(UserError, match="cannot set robot.base_in_world without changing other lines"):
        write_matrix(path, "robot", "base_in_world", np.eye(4))
    assert path.read_text() == dotted
    path.write_text(CELL)
    with pytest.raises(UserError, match="must be a rigid transform"):
        write_matrix(path, "robot", "base_in_world", np.diag([1.0, 1.0, 2.0, 1.0]))
    with pytest.raises(UserError, match="configuration file not found"):
        write_matrix(tmp_path / "missing.toml", "robot", "base_in_world", np.eye(4))
    path.write_text(CELL.replace("height_m = 0.6", "height_m = -3"))  # a file that does not load
    with pytest.raises(UserError, match="camera.height_m"):
        write_matrix(path, "robot", "base_in_world", np.eye(4))
    assert "height_m = -3" in path.read_text() and "[0, 1, 0, -0.5]," in path.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["cell.toml"]  # no temporary file left behind


def touch_args(points: np.ndarray) -> list[str]:
    return ["--touch", *(f"{v:.6f}" for v in points.reshape(-1))]


def test_calibrate_world_prints_writes_and_the_taught_world_maps_the_corners(tmp_path, capsys):
    path = tmp_path / "cell.toml"
    path.write_text(render_default_toml())
    truth = random_t_world_base(np.random.default_rng(6))
    p = to_base(truth, CORNERS_WORLD[:3])
    assert main(["calibrate", "world", "--config", str(path), *touch_args(p), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(result["T_world_base"], truth, atol=1e-5)  # inputs in micrometres
    assert result["floor_length_mm"] == 580.0 and result["floor_width_mm"] == 380.0
    assert result["written"] is False and result["change_deg"] > 10.0
    assert path.read_text() == render_default_toml()  # not written without --write
    assert main(["calibrate", "world", "--config", str(path), *touch_args(p), "--write"]) == 0
    out = capsys.readouterr().out
    assert (
        "floor 580.0 x 380.0 mm" in out and "base_in_world = [\n    [" in out and "written to [robot]" in out
    )
    cfg = load_config(path)
    t_wb = cfg.robot.T_world_base()
    mapped = p @ t_wb[:3, :3].T + t_wb[:3, 3]
    np.testing.assert_allclose(mapped, CORNERS_WORLD[:3], atol=1e-5)  # p1 at (-x, -y), the centre at 0
    old, new = render_default_toml().splitlines(), path.read_text().splitlines()
    i = old.index("base_in_world = [0.0, -0.5, 0.0]")
    assert new[:i] == old[:i] and new[i + 6 :] == old[i + 1 :]  # only base_in_world's line changed
    assert main(["calibrate", "world", "--config", str(path), *touch_args(p), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["change_mm"] < 0.01 and again["change_deg"] < 0.001


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--touch", "0.1", "0.2"], "--touch: expected 9 numbers"),
        (["--touch", *["0.1"] * 8, "x"], "--touch: 'x' is not a number"),
        (["--touch", *["0.1"] * 9], "p1 and p2 are 0.0 mm apart"),
        (["--write", "--touch", *["0.1"] * 9], "--write needs --config"),
        ([], "--touch X1 Y1 Z1 X2 Y2 Z2 X3 Y3 Z3 is required"),
        (
            ["--touch", "-0.29", "0.31", "0", "0.29", "0.31", "0", "0.29", "0.69", "0", "--up", "1"],
            "--up: expected 3",
        ),
    ],
)
def test_calibrate_world_bad_input_is_one_error_line(argv, message, capsys):
    assert main(["calibrate", "world", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1


def test_touch_belongs_to_calibrate_world(capsys):
    assert main(["calibrate", "--touch", *["0.1"] * 9]) == 2
    assert capsys.readouterr().err == "error: --touch belongs to `calibrate world`\n"
