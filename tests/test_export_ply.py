"""`seg2grasp export-ply`: a frame's and a recording's point cloud as PLY, read back through Open3D."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from app.cli import main
from core.frame import Frame, Intrinsics, load_frame, save_frame


def posed_frame(seed: int, w: int = 16, h: int = 12) -> Frame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.4, 0.6, (h, w)).astype(np.float32)
    depth[:2, :3] = 0.0  # no reading: left out of the cloud
    pose = np.eye(4)
    pose[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]  # looking straight down
    pose[:3, 3] = [0.02, -0.01, 0.5]
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Frame(color, depth, Intrinsics(w, h, 20.0, 20.0, 7.5, 5.5), pose)


def test_a_frame_round_trips_through_ply_in_the_world_frame(tmp_path, capsys) -> None:
    save_frame(posed_frame(0), tmp_path / "f")
    frame = load_frame(tmp_path / "f")  # depth as stored (whole millimetres)
    assert main(["export-ply", str(tmp_path / "f"), "--out", str(tmp_path / "f.ply")]) == 0
    cloud = o3d.io.read_point_cloud(str(tmp_path / "f.ply"))
    expect = frame.points_world()[frame.valid]
    assert len(cloud.points) == frame.valid.sum() == 12 * 16 - 6
    np.testing.assert_allclose(np.asarray(cloud.points), expect, atol=1e-6)
    np.testing.assert_allclose(np.asarray(cloud.colors) * 255, frame.color[frame.valid], atol=0.51)
    assert np.all(np.asarray(cloud.points)[:, 2] < 0.11)  # world z up: the floor lies 0.4-0.6 m below
    assert f"{len(expect)} points" in capsys.readouterr().out


def test_a_recording_exports_every_frame_or_one(tmp_path) -> None:
    rec = tmp_path / "rec"
    for i in (1, 2, 3):
        save_frame(posed_frame(i), rec / "frames" / f"{i:06d}")
    assert main(["export-ply", str(rec), "--out", str(tmp_path / "clouds")]) == 0
    assert sorted(p.name for p in (tmp_path / "clouds").iterdir()) == [f"{i:06d}.ply" for i in (1, 2, 3)]
    assert (
        main(["export-ply", str(rec), "--frame", "2", "--voxel", "0.05", "--out", str(tmp_path / "2.ply")])
        == 0
    )
    n = len(o3d.io.read_point_cloud(str(tmp_path / "2.ply")).points)
    assert 0 < n < 12 * 16 - 6  # voxel downsampling merged points


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "x.txt"], "must end in .ply"),
        (["--out", "x.ply", "--voxel", "-1"], "--voxel"),
        (["--out", "x.ply", "--frame", "9"], None),
    ],
)
def test_bad_arguments_give_one_error_line(tmp_path, capsys, args, message) -> None:
    save_frame(posed_frame(0), tmp_path / "f")
    save_frame(posed_frame(0), tmp_path / "rec" / "frames" / "000001")
    src = tmp_path / ("rec" if "--frame" in args else "f")
    args = [a if not a.endswith((".ply", ".txt")) else str(tmp_path / a) for a in args]
    assert main(["export-ply", str(src), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert (message or "no frame 9") in err
