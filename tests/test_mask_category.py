"""`seg2grasp dataset --mask-category`: masked views of catalogue objects rendered alone in the simulated
cell, read back as train-classifier and the exemplar read them."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import json

import numpy as np

from app.cli import main
from pipeline.classify.dataset import read_folder
from pipeline.classify.exemplar import describe
from sim.mask_category import CAMERA_HEIGHTS_M, catalogue


def test_catalogue_covers_every_ycb_object_and_kind():
    entries = catalogue(2, seed=0)
    keys = [e.key for e in entries]
    assert len(keys) == len(set(keys)) == 32 + 6 * 2
    assert {e.spec.category for e in entries} == {"box", "can", "ball", "bottle", "fruit", "toy"}
    again = catalogue(2, seed=0)
    assert [e.spec.size_m for e in again] == [e.spec.size_m for e in entries]  # reproducible


def test_dataset_writes_masked_views_with_depth_and_camera(tmp_path, capsys):
    out = tmp_path / "mc"
    argv = ["dataset", "--mask-category", "--out", str(out), "--views", "4", "--instances", "1"]
    assert main([*argv, "--only", "can-,ball-", "--seed", "3"]) == 0
    assert "8 masked views of 2 objects" in capsys.readouterr().out
    index = json.loads((out / "index.json").read_text())
    assert index["format"] == "seg2grasp-mask-category" and index["objects"] == 2
    names, items = read_folder(out)
    assert names == ["ball", "can"] and len(items) == 8
    assert {it.group for it in items} == {"ball-00", "can-00"}
    heights = sorted({index["images"][f"{it.category}/{it.path.name}"]["camera_height_m"] for it in items})
    assert heights == sorted(CAMERA_HEIGHTS_M)  # the views cycle through the camera heights
    seeds = {index["images"][f"{it.category}/{it.path.name}"]["seed"] for it in items}
    assert len(seeds) == 8  # a fresh drop, pose and light per view
    for it in items:
        rgb, mask = it.load()
        assert mask.any() and not mask.all()  # the object, cut out by its true mask, with a margin
        assert not rgb[~mask].any()  # nothing of the scene outside the mask
        view = it.rgbd()
        assert view is not None
        frame, m = view
        np.testing.assert_array_equal(m, mask)
        pts = frame.points_world()[m & frame.valid]
        # the camera looks down at the bin: the object lies on the floor (z up), in the bin
        assert pts[:, 2].min() > -0.01 and pts[:, 2].max() < 0.2
        assert describe(frame, m, frame.points_world()) is not None
    ball = next(it for it in items if it.category == "ball").rgbd()
    assert ball is not None
    pts = ball[0].points_world()[ball[1] & ball[0].valid]
    radius = index["images"][f"ball/{items[0].path.name}"]["size_m"][0] / 2
    assert abs(float(np.ptp(pts[:, 2])) - radius) < 0.35 * radius  # a ball's visible cap is about r deep


def test_dataset_refuses_to_overwrite_and_needs_a_mode(tmp_path, capsys):
    (tmp_path / "there").mkdir()
    assert main(["dataset", "--mask-category", "--out", str(tmp_path / "there")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["dataset", "--out", str(tmp_path / "new")]) == 2
    assert capsys.readouterr().err == (
        "error: choose one kind of data set: --frames N (the segmenter's frames, the default) "
        "or --mask-category\n"
    )
    assert main(["dataset", "--mask-category", "--out", str(tmp_path / "x"), "--only", "nothing"]) == 2
    assert "no catalogue object's name starts with that" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "new").exists()
