"""The cell configuration: cell.toml documents exactly the defaults; bad files give one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.config import CellConfig, load_config, render_default_toml
from core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_cell_toml_is_the_documented_defaults():
    assert (ROOT / "cell.toml").read_text() == render_default_toml()
    cfg = load_config(ROOT / "cell.toml")
    assert cfg.grasp == CellConfig().grasp and cfg.workspace == CellConfig().workspace
    assert cfg.source == str(ROOT / "cell.toml")


def test_every_field_is_commented():
    lines = render_default_toml().splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.startswith("#") and not line.startswith("["):
            assert lines[i - 1].startswith("# ") and len(lines[i - 1]) > 4, f"no comment above {line!r}"


def test_partial_file_overrides_only_what_it_names(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text("[grasp]\ncup_radius_m = 0.02\nw_theta = 1\n")
    cfg = load_config(p)
    assert cfg.grasp.cup_radius_m == 0.02 and cfg.grasp.w_theta == 1.0
    assert cfg.grasp.psi == CellConfig().grasp.psi
    assert cfg.segmentation == CellConfig().segmentation


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[grasp]\ncup_radius = 0.02\n", "unknown configuration key: grasp.cup_radius"),
        ("[nonsense]\n", "unknown configuration key: nonsense"),
        ('[grasp]\ncup_radius_m = "big"\n', "grasp.cup_radius_m: expected a finite number"),
        ("[grasp]\npsi = 2.5\n", "grasp.psi: expected an integer"),
        ("[grasp]\npsi = 99\n", "grasp.psi must lie in"),
        ("[grasp]\nw_theta = -1\n", r"grasp.w_theta must lie in \[0, 1000\], got -1"),
        ("[grasp]\nw_theta = 1\nweight_angle = 1\n", "are the same field: keep w_theta"),
        ("[grasp]\ncup_radius_m = 0\n", r"grasp.cup_radius_m must lie in \[0.003, 0.1\], got 0"),
        ("[grasp]\ndelta_deg = 90\n", "grasp.delta_deg must lie in"),
        ('[segmentation]\nbackend = "magic"\n', "segmentation.backend: 'magic' is not one of"),
        ("[workspace]\nmin = [0, 0]\n", "workspace.min: expected a list of 3 numbers"),
        ("[workspace]\nmin = [1, 1, 1]\n", "workspace.min must be below workspace.max"),
        ("grasp = 3\n", "grasp: expected a table"),
        ("[grasp\n", "not valid TOML"),
    ],
)
def test_bad_files(tmp_path, text, message):
    p = tmp_path / "cell.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message) as e:
        load_config(p)
    assert "\n" not in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="configuration file not found"):
        load_config(tmp_path / "nope.toml")


def test_the_former_weight_names_are_read_with_a_warning(tmp_path, capsys):
    p = tmp_path / "old.toml"
    p.write_text("[grasp]\nweight_angle = 2\nweight_distance = 1\nweight_count = 1\n")
    cfg = load_config(p)
    assert (cfg.grasp.w_theta, cfg.grasp.w_d, cfg.grasp.w_g) == (2.0, 1.0, 1.0)
    err = capsys.readouterr().err
    assert "grasp.weight_angle is deprecated, read as grasp.w_theta" in err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[robot]\nbase_in_world = [1, 2]\n", "robot.base_in_world: expected a list of 3 numbers or a 4x4"),
        (
            "[robot]\nbase_in_world = [[1,0,0,0],[0,1,0,0],[0,0,2,0],[0,0,0,1]]\n",
            "robot.base_in_world must be a rigid transform",
        ),
        ("[camera]\nT_base_camera = [[1, 0, 0]]\n", "camera.T_base_camera must be a finite 4x4 matrix"),
        (
            "[camera]\nT_tool_camera = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 1]]\n",
            "camera.T_tool_camera must be a rigid transform",
        ),
        (
            "[camera]\nT_tool_camera = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]]\n",
            r"camera.T_tool_camera must lie in \[-1, 1\], got 2 \(a wrist camera within 1 m of the TCP",
        ),
        ('[camera]\nbackend = "kinect"\n', "camera.backend: 'kinect' is not one of"),
        ("[camera]\ndepth_width = 640\n", "camera.depth_width and camera.depth_height must both be 0"),
        ("[camera]\nframe_timeout_s = 0\n", "camera.frame_timeout_s must be positive"),
        ('[camera]\npreset = "fast"\n', "camera.preset: 'fast' is not one of"),
        ("[calibration]\nposes = 2\n", r"calibration.poses must lie in \[3, 200\], got 2"),
        ("[calibration]\nmarker_m = 0.05\n", "calibration.marker_m must be positive and smaller"),
        ('[calibration]\ndictionary = "5X5"\n', "calibration.dictionary: '5X5' is not a cv2.aruco"),
    ],
)
def test_bad_camera_and_pose_fields(tmp_path, text, message):
    p = tmp_path / "cell.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(p)


def test_base_in_world_takes_a_position_or_a_full_pose(tmp_path):
    assert CellConfig().robot.T_world_base().tolist() == [
        [1, 0, 0, 0],
        [0, 1, 0, -0.5],
        [0, 0, 1, 0],
        [0, 0, 0, 1],
    ]
    assert CellConfig().T_world_camera() is None  # no configured camera pose: the simulator's own
    p = tmp_path / "cell.toml"
    p.write_text(
        "[robot]\nbase_in_world = [[0, -1, 0, 0.1], [1, 0, 0, -0.5], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
        "[camera]\nT_base_camera = [[1, 0, 0, 0], [0, -1, 0, 0.5], [0, 0, -1, 0.6], [0, 0, 0, 1]]\n"
    )
    cfg = load_config(p)
    t_wc = cfg.T_world_camera()
    assert t_wc is not None
    # The camera 0.5 m along the base's y, which is the world's -x: world x = 0.1 - 0.5.
    assert t_wc[:3, 3].tolist() == pytest.approx([-0.4, -0.5, 0.6])
    assert t_wc[:3, 2].tolist() == pytest.approx([0, 0, -1])  # still looking down


def test_the_example_cell_files_load_and_paper_toml_spells_out_the_defaults():
    from core.config.cell import to_dict

    examples = Path(__file__).resolve().parent.parent / "examples"
    for path in sorted(examples.glob("*.toml")):
        load_config(path)  # every example is a valid cell file
    assert to_dict(load_config(examples / "paper.toml")) == to_dict(CellConfig())
