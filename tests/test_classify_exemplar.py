"""The exemplar classifier: taught categories by colour, size and shape; open-set unknowns; the store."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.classify import UNKNOWN, make_classifier
from pipeline.classify.exemplar import ExemplarClassifier
from pipeline.config import Category, CellConfig, ClassificationConfig, VocabularyConfig
from pipeline.errors import UserError
from pipeline.frame import Frame, Intrinsics

H, W = 120, 160
K = Intrinsics(W, H, 150.0, 150.0, W / 2, H / 2)
FLOOR = 0.6


def scene(objects: list[dict], seed: int = 0) -> tuple[Frame, list[np.ndarray]]:
    """Ray-cast boxes (flat tops), spheres and lying cylinders over a grey floor, top-down camera.

    Each object: {"kind": "box"|"sphere"|"cylinder", "at": (x, y) camera metres, "size": metres (box: side,
    sphere/cylinder: radius), "rgb": (r, g, b)}. Returns the frame and one mask per object.
    """
    rng = np.random.default_rng(seed)
    u = (np.arange(W) - K.cx) / K.fx
    v = (np.arange(H) - K.cy) / K.fy
    uu, vv = np.meshgrid(u, v)
    depth = np.full((H, W), FLOOR)
    color = np.empty((H, W, 3))
    color[:] = (110, 110, 110)
    ids = np.zeros((H, W), int)
    for i, o in enumerate(objects, start=1):
        x, y = o["at"]
        s = o["size"]
        if o["kind"] == "box":
            t = np.where(
                (np.abs(uu * (FLOOR - s) - x) < s / 2) & (np.abs(vv * (FLOOR - s) - y) < s / 2),
                FLOOR - s,
                np.inf,
            )
        elif o["kind"] == "sphere":
            c = np.array([x, y, FLOOR - s])
            dirs = np.stack([uu, vv, np.ones_like(uu)], -1)
            a = (dirs**2).sum(-1)
            b = -2 * (dirs @ c)
            disc = b * b - 4 * a * (c @ c - s * s)
            t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        else:  # cylinder lying along camera x, length 4 radii
            zc = FLOOR - s
            a = vv**2 + 1
            b = -2 * (vv * y + zc)
            disc = b * b - 4 * a * (y * y + zc * zc - s * s)
            t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
            t = np.where(np.abs(uu * np.where(np.isfinite(t), t, 0) - x) < 2 * s, t, np.inf)
        hit = t < depth
        depth[hit] = t[hit]
        ids[hit] = i
        shade = rng.normal(1.0, 0.03, (H, W, 1))
        color[hit] = np.asarray(o["rgb"], float) * shade[hit]
    depth = depth + rng.normal(0, 0.0005, depth.shape)
    frame = Frame(np.clip(color, 0, 255).astype(np.uint8), depth.astype(np.float32), K)
    return frame, [ids == i for i in range(1, len(objects) + 1)]


def classifier(tmp_path: Path, names: list[str], min_confidence: float = 0.5) -> ExemplarClassifier:
    cfg = CellConfig(
        classification=ClassificationConfig(min_confidence=min_confidence, exemplar_file="store/ex.json"),
        vocabulary=VocabularyConfig([Category(n) for n in names]),
    )
    clf = make_classifier(cfg, base_dir=tmp_path)
    assert isinstance(clf, ExemplarClassifier)
    return clf


def teach(clf: ExemplarClassifier, obj: dict, category: str, seed: int = 0) -> None:
    frame, (mask,) = scene([obj], seed)
    clf.teach(frame, mask, frame.points_camera(), category)


RED, BLUE, GREEN, YELLOW = (200, 30, 30), (30, 40, 190), (40, 170, 50), (230, 210, 20)


def test_colour_distinguishes_taught_objects(tmp_path):
    clf = classifier(tmp_path, ["red", "blue"])
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": BLUE}, "blue")
    frame, masks = scene(
        [
            {"kind": "box", "at": (-0.08, 0.0), "size": 0.058, "rgb": BLUE},
            {"kind": "box", "at": (0.08, 0.02), "size": 0.062, "rgb": (190, 40, 35)},
        ],
        seed=5,
    )
    labels = clf.classify(frame, masks, frame.points_camera())
    assert [lb.label for lb in labels] == ["blue", "red"]
    assert all(lb.confidence > 0.8 for lb in labels)
    assert labels[0].top_k[0][0] == "blue" and labels[0].top_k[1][0] == "red"
    assert labels[0].top_k[0][1] > labels[0].top_k[1][1]


def test_size_distinguishes_objects_of_one_colour(tmp_path):
    clf = classifier(tmp_path, ["small", "large"])
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.04, "rgb": GREEN}, "small")
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.10, "rgb": GREEN}, "large")
    frame, masks = scene(
        [
            {"kind": "box", "at": (-0.08, 0.0), "size": 0.095, "rgb": GREEN},
            {"kind": "box", "at": (0.09, 0.0), "size": 0.045, "rgb": GREEN},
        ],
        seed=3,
    )
    labels = clf.classify(frame, masks, frame.points_camera())
    assert [lb.label for lb in labels] == ["large", "small"]
    assert all(lb.confidence >= 0.5 for lb in labels)


def test_shape_distinguishes_ball_box_and_cylinder(tmp_path):
    clf = classifier(tmp_path, ["box", "ball", "can"])
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.07, "rgb": RED}, "box")
    teach(clf, {"kind": "sphere", "at": (0, 0), "size": 0.035, "rgb": RED}, "ball")
    teach(clf, {"kind": "cylinder", "at": (0, 0), "size": 0.035, "rgb": RED}, "can")
    frame, masks = scene(
        [
            {"kind": "sphere", "at": (-0.1, -0.05), "size": 0.033, "rgb": RED},
            {"kind": "box", "at": (0.1, -0.05), "size": 0.068, "rgb": RED},
            {"kind": "cylinder", "at": (0.0, 0.08), "size": 0.036, "rgb": RED},
        ],
        seed=9,
    )
    labels = clf.classify(frame, masks, frame.points_camera())
    assert [lb.label for lb in labels] == ["ball", "box", "can"]


def test_unknown_with_nothing_taught_and_below_threshold(tmp_path):
    clf = classifier(tmp_path, ["red"])
    frame, masks = scene([{"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}])
    (lb,) = clf.classify(frame, masks, frame.points_camera())
    assert (lb.label, lb.confidence, lb.top_k) == (UNKNOWN, 0.0, [])

    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    frame, masks = scene(
        [
            {"kind": "sphere", "at": (0, 0), "size": 0.05, "rgb": YELLOW},
            {"kind": "box", "at": (0.1, 0), "size": 0.06, "rgb": RED},
        ],
        seed=2,
    )
    novel, known = clf.classify(frame, masks, frame.points_camera())
    assert novel.label == UNKNOWN
    assert 0.0 < novel.confidence < 0.5  # reported honestly, not zeroed
    assert novel.top_k[0][0] == "red"
    assert known.label == "red" and known.confidence > 0.9

    # the same match under a stricter threshold is not a guess either
    strict = classifier(tmp_path, ["red"], min_confidence=0.99)
    (lb,) = strict.classify(frame, masks[1:], frame.points_camera())
    assert lb.label == UNKNOWN and lb.confidence == known.confidence


def test_store_persists_atomically_and_reloads(tmp_path):
    clf = classifier(tmp_path, ["red", "blue"])
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": BLUE}, "blue")
    store = tmp_path / "store" / "ex.json"
    data = json.loads(store.read_text())
    assert [e["category"] for e in data["examples"]] == ["red", "blue"]
    assert sorted(p.name for p in store.parent.iterdir()) == ["ex.json"]  # no temporary left behind

    again = classifier(tmp_path, ["red", "blue"])
    assert again.examples == clf.examples
    frame, masks = scene([{"kind": "box", "at": (0.05, 0), "size": 0.06, "rgb": BLUE}], seed=4)
    pts = frame.points_camera()
    assert again.classify(frame, masks, pts) == clf.classify(frame, masks, pts)
    assert again.classify(frame, masks, pts)[0].label == "blue"

    store.write_text("{not json")
    with pytest.raises(UserError, match="ex.json: not a readable exemplar store"):
        classifier(tmp_path, ["red", "blue"])


def test_vocabulary_rename_and_remove(tmp_path):
    clf = classifier(tmp_path, ["red", "blue"])
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": BLUE}, "blue")
    frame, masks = scene(
        [
            {"kind": "box", "at": (-0.08, 0), "size": 0.06, "rgb": RED},
            {"kind": "box", "at": (0.08, 0), "size": 0.06, "rgb": BLUE},
        ],
        seed=1,
    )
    pts = frame.points_camera()

    clf.set_vocabulary([Category("tomato soup"), Category("blue")], renames={"red": "tomato soup"})
    assert [lb.label for lb in clf.classify(frame, masks, pts)] == ["tomato soup", "blue"]
    clf.rename("blue", "detergent")
    assert [lb.label for lb in clf.classify(frame, masks, pts)] == ["tomato soup", "detergent"]
    with pytest.raises(UserError, match="already exists"):
        clf.rename("detergent", "tomato soup")

    clf.set_vocabulary([Category("detergent"), Category("new")])
    labels = clf.classify(frame, masks, pts)
    assert labels[0].label == UNKNOWN and labels[1].label == "detergent"
    stored = json.loads((tmp_path / "store" / "ex.json").read_text())
    assert [e["category"] for e in stored["examples"]] == ["detergent"]
    assert clf.counts() == {"detergent": 1, "new": 0}

    with pytest.raises(UserError, match="unknown category 'red'"):
        clf.teach(frame, masks[0], pts, "red")
    with pytest.raises(UserError, match="fewer than 20 pixels"):
        clf.teach(frame, np.zeros((H, W), bool), pts, "new")


def test_store_keeps_examples_outside_a_config_vocabulary_until_removed(tmp_path):
    clf = classifier(tmp_path, ["red", "blue"])
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    narrow = classifier(tmp_path, ["blue"])  # a config that does not list "red" loses nothing on disk
    assert narrow.counts() == {"blue": 0}
    teach(narrow, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": BLUE}, "blue")
    assert [e.category for e in classifier(tmp_path, ["red", "blue"]).examples] == ["red", "blue"]
