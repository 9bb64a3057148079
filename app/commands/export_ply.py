"""`seg2grasp export-ply`: a frame's or a recording's coloured point cloud as PLY (CloudCompare, MeshLab).

Examples:
    seg2grasp export-ply out/frame --out frame.ply                      # one frame directory
    seg2grasp export-ply recordings/20261216-101500 --out clouds/       # every frame of a recording
    seg2grasp export-ply recordings/20261216-101500 --frame 12 --out f12.ply --voxel 0.004

Points are in the world frame (z up, metres) when the frame has `T_world_camera`, else in the camera frame;
pixels without a depth reading are left out; colours are the frame's RGB. Written with Open3D
(binary little-endian PLY with x, y, z as doubles and red, green, blue as bytes).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.recording import FRAMES_DIR, frame_dirs
from core.errors import UserError
from core.frame import Frame, load_frame


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", help="a frame directory, or a recording directory (with frames/)")
    parser.add_argument(
        "--out", required=True, help="the .ply file (one frame), or a directory (a whole recording)"
    )
    parser.add_argument("--frame", type=int, default=None, help="a recording: export only this frame id")
    parser.add_argument("--voxel", type=float, default=0.0, help="voxel downsampling size, metres (0: none)")
    parser.add_argument("--ascii", action="store_true", help="write ASCII PLY instead of binary")


def frame_cloud(frame: Frame, voxel_m: float = 0.0):  # noqa: ANN201 - an open3d PointCloud (imported lazily)
    """The frame's valid pixels as an Open3D point cloud with colours (world frame when posed)."""
    import open3d as o3d

    pts = frame.points_world()[frame.valid].astype(np.float64)
    rgb = frame.color[frame.valid].astype(np.float64) / 255.0
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.colors = o3d.utility.Vector3dVector(rgb)
    if voxel_m > 0:
        cloud = cloud.voxel_down_sample(voxel_m)
    return cloud


def write_ply(frame: Frame, path: Path, voxel_m: float = 0.0, ascii_ply: bool = False) -> int:
    """Write the frame's cloud to `path` (.ply); returns the number of points written."""
    import open3d as o3d

    cloud = frame_cloud(frame, voxel_m)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(path), cloud, write_ascii=ascii_ply):
        raise UserError(f"{path}: could not write the PLY file")
    return len(cloud.points)


def run(args: argparse.Namespace) -> int:
    src, out = Path(args.source), Path(args.out)
    if not np.isfinite(args.voxel) or args.voxel < 0:
        raise UserError(f"--voxel must be a finite size >= 0 metres, got {args.voxel}")
    if (src / FRAMES_DIR).is_dir():
        dirs = frame_dirs(src)
        if args.frame is not None:
            dirs = [p for p in dirs if p.name.isdigit() and int(p.name) == args.frame]
            if not dirs:
                raise UserError(f"{src}: the recording has no frame {args.frame}")
        if not dirs:
            raise UserError(f"{src}: the recording holds no frames")
        single = args.frame is not None and out.suffix.lower() == ".ply"
        if not single and out.suffix:
            raise UserError(f"--out {out}: a whole recording is written to a directory, not a file")
        for d in dirs:
            dest = out if single else out / f"{d.name}.ply"
            n = write_ply(load_frame(d), dest, args.voxel, args.ascii)
            print(f"{dest}: {n} points")
        return 0
    if out.suffix.lower() != ".ply":
        raise UserError(f"--out {out}: the file name must end in .ply")
    if out.is_dir():
        raise UserError(f"--out {out}: is a directory")
    n = write_ply(load_frame(src), out, args.voxel, args.ascii)
    print(f"{out}: {n} points")
    return 0
