"""Bad input to the command line, as one table: every case ends in exactly one `error:` line naming what is
wrong and exit status 2, with nothing else on stdout or stderr (no traceback, no OpenCV warning, read at
the file-descriptor level), and the cell file's ranges (every number has one; booleans are not numbers)."""

from __future__ import annotations

import dataclasses
import json
import shutil
import typing
from pathlib import Path

import cv2
import numpy as np
import pytest
from perception_helpers import box, scene

from app.cli import main
from core.config import CellConfig, load_config
from core.config.ranges import RANGES
from core.errors import ConfigError
from core.frame import save_frame


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    """A good frame and a bad copy of it for each case, bad cell files, a recording without frames."""
    root = tmp_path_factory.mktemp("bad")
    good = root / "frame"
    save_frame(scene(box(0.0, 0.0, 0.05, 0.05, 0.05)), good)

    def variant(name: str, edit) -> None:
        d = root / name
        shutil.copytree(good, d)
        edit(d)

    def camera(d: Path, **changes) -> None:
        cam = json.loads((d / "camera.json").read_text())
        cam.update(changes)
        (d / "camera.json").write_text(json.dumps(cam))

    variant("camera-latin1", lambda d: (d / "camera.json").write_bytes(b'{"width": 320, "fx": "\xe9"}'))
    variant("objects-latin1", lambda d: (d / "objects.json").write_bytes(b'{"1": "\xff\xfe"}'))
    variant("zero-pose", lambda d: camera(d, T_world_camera=[[0.0] * 4] * 4))
    variant("nan-pose", lambda d: camera(d, T_world_camera=[[float("nan")] * 4] * 4))
    variant("text-color", lambda d: (d / "color.png").write_text("not an image"))
    variant("cut-depth", lambda d: (d / "depth.png").write_bytes((good / "depth.png").read_bytes()[:120]))
    variant("rgb-depth", lambda d: shutil.copy(good / "color.png", d / "depth.png"))
    # 8000 x 8000: refused from the PNG header, before anything is decoded (it would need gigabytes).
    huge = np.zeros((8000, 8000), np.uint8)
    variant("huge", lambda d: cv2.imwrite(str(d / "color.png"), huge))
    cells = {
        "latin1.toml": b"[grasp]\nw_theta = 1 # \xe9\n",
        "voxel0.toml": b"[app]\ncloud_voxel_m = 0\n",
        "iterations.toml": b"[filtering]\nransac_iterations = -3\n",
        "area.toml": b"[segmentation]\nmin_area_px = 0\n",
        "tolerance.toml": b"[filtering]\nransac_tolerance_m = 0.0\n",
        "threads.toml": b"[classification]\nthreads = 0\n",
        "weights.toml": b"[grasp]\nw_theta = 1e308\nw_d = 1e308\n",
        "bool.toml": b"[grasp]\npsi = true\n",
        "nested.toml": b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n",
        "hash.toml": b"[[app.users]]\nname = 'a'\nrole = 'viewer'\npassword_hash = 'plain'\n",
    }
    for name, data in cells.items():
        (root / name).write_bytes(data)
    (root / "a-directory").mkdir()
    (root / "recording" / "frames").mkdir(parents=True)
    (root / "recording" / "log.jsonl").write_bytes(b'{"kind": "start"}\n{"kind": "fr\xc3')
    return root


CASES = [
    (["detect", "camera-latin1"], "camera-latin1/camera.json: not UTF-8 text"),
    (["detect", "objects-latin1"], "objects-latin1/objects.json: not UTF-8 text"),
    (["detect", "frame", "--config", "latin1.toml"], "latin1.toml: not UTF-8 text"),
    (["detect", "frame", "--config", "a-directory"], "a-directory: is a directory"),
    (["detect", "frame", "--config", "nested.toml"], "nested.toml: not valid TOML"),
    (["detect", "zero-pose"], "T_world_camera must be a rigid transform"),
    (["detect", "nan-pose"], "T_world_camera must be a finite 4x4 matrix"),
    (["detect", "frame", "--save-masks", "a-directory"], "a-directory: is a directory"),
    (["detect", "frame", "--save-masks", "masks"], "masks: the file name must end in .png"),
    (["detect", "frame", "--save-masks", "no/such/dir/m.png"], "could not write the PNG: no directory"),
    (["detect", "frame", "--weights", "1e308,1e308,1"], "--weights: w_theta must be at most 1000"),
    (["detect", "frame", "--weights", "1e999,1,1"], "--weights: w_theta must be a finite number"),
    (["detect", "frame", "--config", "weights.toml"], "grasp.w_theta must lie in [0, 1000], got 1e+308"),
    (["detect", "frame", "--config", "bool.toml"], "grasp.psi: expected an integer, got True"),
    (
        ["detect", "frame", "--config", "iterations.toml"],
        "filtering.ransac_iterations must lie in [1, 100000]",
    ),
    (["detect", "frame", "--config", "area.toml"], "segmentation.min_area_px must lie in [1, 1e+07], got 0"),
    (["detect", "frame", "--config", "tolerance.toml"], "filtering.ransac_tolerance_m must be positive"),
    (["detect", "frame", "--config", "threads.toml"], "classification.threads must lie in [1, 64], got 0"),
    (["detect", "text-color"], "text-color/color.png: not a PNG image"),
    (["detect", "cut-depth"], "cut-depth/depth.png: not a readable PNG image (damaged or truncated)"),
    (["detect", "rgb-depth"], "rgb-depth/depth.png: expected a 16-bit single-channel PNG"),
    (["detect", "frame", "--masks", "missing.png"], "missing.png: not a readable PNG image (no such file)"),
    (["detect", "frame", "--masks", "a-directory"], "a-directory: is a directory"),
    (["detect", "huge"], "8000x8000 pixels is larger than the largest frame accepted, 4096x3072"),
    (["detect", "frame/camera.json"], "frame directory not found"),
    (["serve", "--config", "voxel0.toml"], "app.cloud_voxel_m must lie in [0.001, 0.1], got 0"),
    (["serve", "--config", "hash.toml"], "app.users[0].password_hash must be an argon2id hash"),
    (["serve", "--token-file", "no-such-file"], "token file not found: no-such-file"),
    (["serve", "--tls-cert", "frame/camera.json"], "--tls-cert and --tls-key go together"),
    (["serve", "--tls-cert", "latin1.toml", "--tls-key", "latin1.toml"], "cannot load them"),
    (["rerun", "recording", "--tolerance-mm", "nan"], "--tolerance-mm must lie in [0, 1000]"),
    (["rerun", "recording"], "recording: the recording holds no frames"),
    (["export-ply", "huge", "--out", "huge.ply"], "larger than the largest frame accepted"),
]


@pytest.mark.parametrize(("argv", "message"), CASES, ids=[" ".join(a)[:50] for a, _ in CASES])
def test_bad_input_is_one_error_line(files, capfd, monkeypatch, argv, message):
    monkeypatch.chdir(files)
    rc = main(argv)
    out, err = capfd.readouterr()
    assert rc == 2 and out == "", (rc, out)
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert message in err, err


def _numeric(tp: typing.Any) -> bool:
    """Whether a field's type holds numbers (int or float, alone or inside lists, tuples and unions)."""
    if tp in (int, float):
        return True
    return any(_numeric(a) for a in typing.get_args(tp))


def test_every_number_of_the_cell_file_has_a_range():
    missing = []

    def walk(cls: type, key: str) -> None:
        for f in dataclasses.fields(cls):
            tp = typing.get_type_hints(cls)[f.name]
            inner = typing.get_args(tp)[0] if typing.get_origin(tp) is list else None
            if inner is not None and dataclasses.is_dataclass(inner):
                walk(inner, f"{key}.{f.name}")
            elif dataclasses.is_dataclass(tp):
                walk(tp, f.name)
            elif _numeric(tp) and f"{key}.{f.name}".lstrip(".") not in RANGES:
                missing.append(f"{key}.{f.name}".lstrip("."))

    walk(CellConfig, "")
    assert not missing, f"numeric fields without a range in core/config/ranges.py: {missing}"
    # And the defaults lie in their ranges (the documented cell.toml loads).
    load_config(Path(__file__).resolve().parents[1] / "cell.toml")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[grasp]\nw_theta = true\n", "grasp.w_theta: expected a finite number, got True"),
        ("[grasp]\nphi_deg = 0\n", "grasp.phi_deg must be positive and at most 90, got 0"),
        ("[app]\nport = 70000\n", "app.port must lie in [0, 65535], got 70000 (0 picks a free port)"),
        ("[app]\ntoken_ttl_s = 1\n", "app.token_ttl_s must lie in [60, 2.592e+06], got 1"),
        ('[app]\nallowed_hosts = ["http://x"]\n', "app.allowed_hosts[0]: 'http://x' is not a host name"),
        ('[app]\nhost = " "\n', "app.host must name an address"),
        ("[robot]\nhome_q = [0, 0, 0, 0, 0, 99]\n", "robot.home_q must lie in [-6.28319, 6.28319], got 99"),
        (
            "[[vocabulary.categories]]\nname = 'a'\nplace = [0, 0, 9]\n",
            "vocabulary.categories[0].place must lie in [-3, 3], got 9",
        ),
        (
            "[[app.users]]\nname = 'a'\nrole = 'viewer'\npassword_hash = 'x'\n"
            "[[app.users]]\nname = 'a'\nrole = 'viewer'\npassword_hash = 'y'\n",
            "app.users: user names must be unique",
        ),
        ("[grasp]\nw_theta = 0\nw_d = 0\nw_g = 0\n", "grasp weights must not all be zero"),
        (
            "[filtering]\nhold_tilt_deg = 0\n",
            "filtering.hold_tilt_deg must be positive and at most 90, got 0",
        ),
        ("[robot]\ncontact_press_m = 0.05\n", "robot.contact_press_m must lie in [0, 0.03], got 0.05"),
        ("[robot]\nwithdraw_m = 0.1\napproach_offset_m = 0.05\n", "robot.withdraw_m must be at most"),
    ],
)
def test_cell_file_values_out_of_range(tmp_path, text, message):
    p = tmp_path / "cell.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert message in str(e.value) and "\n" not in str(e.value)
