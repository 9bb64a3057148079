"""The exemplar classifier: taught categories by colour, size and shape; open-set unknowns; the store;
labels that stay put in the simulated cell."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import json
from pathlib import Path

import numpy as np
import pytest

from core.config import Category, CellConfig, ClassificationConfig, VocabularyConfig
from core.errors import UserError
from core.frame import Frame
from pipeline.classify import UNKNOWN, make_classifier
from pipeline.classify.exemplar import ExemplarClassifier
from pipeline.synthetic import Box, Cylinder, Sphere, default_intrinsics, render

H, W = 144, 160
K = default_intrinsics(W, H)


def scene(objects: list[dict], seed: int = 0) -> tuple[Frame, list[np.ndarray]]:
    """Boxes (cubes), spheres and lying cylinders on the bin floor, ray-cast by `pipeline.synthetic` with
    its depth noise and edge holes, each recoloured to a chosen RGB (keeping the renderer's shading).

    Each object: {"kind": "box"|"sphere"|"cylinder", "at": (x, y) world metres, "size": metres (box: side,
    sphere/cylinder: radius; a cylinder is 4 radii long, along world x), "rgb": (r, g, b)}.
    Returns the frame and one ground-truth mask per object.
    """
    prims = []
    for o in objects:
        x, y = o["at"]
        s = o["size"]
        if o["kind"] == "box":
            prims.append(Box(np.array([x, y, s / 2]), np.eye(3), np.full(3, s / 2)))
        elif o["kind"] == "sphere":
            prims.append(Sphere(np.array([x, y, s]), s))
        else:
            prims.append(Cylinder(np.array([x, y, s]), np.array([1.0, 0.0, 0.0]), s, 2 * s))
    frame = render(prims, K, seed=seed)
    masks = [frame.gt_masks == i for i in range(1, len(objects) + 1)]
    color = frame.color.astype(np.float64)
    for o, m in zip(objects, masks, strict=True):
        luma = color[m].mean(axis=1)
        color[m] = np.asarray(o["rgb"], float) * (luma / luma.mean())[:, None]
    frame.color = np.clip(color, 0, 255).astype(np.uint8)
    return frame, masks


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
    clf.teach(frame, mask, frame.points_world(), category)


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
    labels = clf.classify(frame, masks, frame.points_world())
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
    labels = clf.classify(frame, masks, frame.points_world())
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
    labels = clf.classify(frame, masks, frame.points_world())
    assert [lb.label for lb in labels] == ["ball", "box", "can"]


def test_unknown_with_nothing_taught_and_below_threshold(tmp_path):
    clf = classifier(tmp_path, ["red"])
    frame, masks = scene([{"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}])
    (lb,) = clf.classify(frame, masks, frame.points_world())
    assert (lb.label, lb.confidence, lb.top_k) == (UNKNOWN, 0.0, [])

    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    frame, masks = scene(
        [
            {"kind": "sphere", "at": (0, 0), "size": 0.05, "rgb": YELLOW},
            {"kind": "box", "at": (0.1, 0), "size": 0.06, "rgb": RED},
        ],
        seed=2,
    )
    novel, known = clf.classify(frame, masks, frame.points_world())
    assert novel.label == UNKNOWN
    assert 0.0 < novel.confidence < 0.5  # reported honestly, not zeroed
    assert novel.top_k[0][0] == "red"
    assert known.label == "red" and known.confidence > 0.85

    # the same match under a stricter threshold is not a guess either
    strict = classifier(tmp_path, ["red"], min_confidence=0.99)
    (lb,) = strict.classify(frame, masks[1:], frame.points_world())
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
    pts = frame.points_world()
    assert again.classify(frame, masks, pts) == clf.classify(frame, masks, pts)
    assert again.classify(frame, masks, pts)[0].label == "blue"

    store.write_text("{not json")
    with pytest.raises(UserError, match="ex.json: not a readable exemplar store"):
        classifier(tmp_path, ["red", "blue"])
    store.write_text(json.dumps({"version": 1, "examples": []}))
    with pytest.raises(UserError, match="version 1 \\(an earlier descriptor\\): remove it and teach again"):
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
    pts = frame.points_world()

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


def test_classify_in_pool_threads_while_the_controller_teaches(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    clf = classifier(tmp_path, ["red", "blue"])
    teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    frame, masks = scene(
        [
            {"kind": "box", "at": (-0.08, 0), "size": 0.06, "rgb": RED},
            {"kind": "box", "at": (0.08, 0), "size": 0.06, "rgb": BLUE},
        ],
        seed=6,
    )
    pts = frame.points_world()
    with ThreadPoolExecutor(2) as pool:
        futures = [pool.submit(clf.classify, frame, masks, pts) for _ in range(8)]
        for i in range(4):  # one box seen at four places (a lone view would make every other one novel)
            teach(
                clf, {"kind": "box", "at": (0.03 * i - 0.05, 0.02), "size": 0.06, "rgb": BLUE}, "blue", seed=i
            )
        results = [f.result() for f in futures]
    assert all(r[0].label == "red" for r in results)  # every snapshot agrees on the taught red box
    assert clf.counts() == {"red": 1, "blue": 4}
    assert len(json.loads((tmp_path / "store" / "ex.json").read_text())["examples"]) == 5
    assert clf.classify(frame, masks, pts)[1].label == "blue"


def test_unwritable_store_is_one_error_and_keeps_memory(tmp_path):
    (tmp_path / "store").write_text("a file where the store's folder should be")
    clf = classifier(tmp_path, ["red"])
    with pytest.raises(UserError, match="ex.json: cannot write the exemplar store") as e:
        teach(clf, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "red")
    assert "\n" not in str(e.value)
    assert clf.examples == []


def test_learned_weights_ignore_colour_that_does_not_follow_the_category(tmp_path):
    clf = classifier(tmp_path, ["box", "ball"])
    colours = [RED, BLUE, GREEN, YELLOW]
    for i, rgb in enumerate(colours):  # every colour is taught as a box and, differently sized, a ball
        teach(clf, {"kind": "box", "at": (0, 0), "size": 0.05 + 0.01 * i, "rgb": rgb}, "box", seed=i)
        ball_rgb = colours[(i + 1) % 4]
        teach(
            clf, {"kind": "sphere", "at": (0, 0), "size": 0.025 + 0.004 * i, "rgb": ball_rgb}, "ball", seed=i
        )
    assert clf.weights["colour"] < 0.1 < clf.weights["shape"]
    cal = clf.calibration
    assert cal.tau != 0.1 and 0.15 <= cal.novelty <= 1.5  # the scale was fitted, not the defaults

    frame, masks = scene(
        [
            {"kind": "sphere", "at": (-0.08, 0), "size": 0.03, "rgb": RED},
            {"kind": "box", "at": (0.08, 0), "size": 0.06, "rgb": (200, 30, 160)},
            {"kind": "cylinder", "at": (0.0, 0.1), "size": 0.03, "rgb": RED},
        ],
        seed=11,
    )
    ball, box, can = clf.classify(frame, masks, frame.points_world())
    assert (ball.label, box.label) == ("ball", "box")
    assert ball.confidence > 0.5 and box.confidence > 0.5
    assert can.label == UNKNOWN  # a lying cylinder is neither: the calibrated scale still rejects it

    prior = classifier(tmp_path / "one", ["box", "ball"])  # one example each: the priors, colour counts
    teach(prior, {"kind": "box", "at": (0, 0), "size": 0.06, "rgb": RED}, "box")
    teach(prior, {"kind": "sphere", "at": (0, 0), "size": 0.03, "rgb": BLUE}, "ball")
    assert prior.weights == pytest.approx({"colour": 0.5, "size": 0.3, "shape": 0.2})


def test_labels_of_unmoved_objects_stay_put_across_frames(tmp_path):
    """The simulated cell's settled heap rendered three times (new sensor noise, same poses), classified
    by the default taught as the bench teaches: every object keeps its label and confidence."""
    from pipeline.fusion import prepare
    from sim.bench import teach_from_heaps
    from sim.cell import SimCell

    cfg = CellConfig(classification=ClassificationConfig(exemplar_file="ex.json"))
    clf = make_classifier(cfg, base_dir=tmp_path)
    assert isinstance(clf, ExemplarClassifier)
    assert teach_from_heaps(cfg, clf) >= 20
    cell = SimCell(cfg, "medium", 5, time_scale=0.0)
    try:
        frames = [cell.render() for _ in range(3)]
        workspace = cell.workspace()
    finally:
        cell.close()
    assert not np.array_equal(frames[0].depth, frames[1].depth)  # new noise on every frame
    keys = [
        k
        for k in frames[0].gt_objects or {}
        if all(np.count_nonzero((f.gt_masks == int(k)) & f.valid) >= 400 for f in frames)
    ]
    assert len(keys) >= 8
    points = [prepare(f, workspace).points for f in frames]
    runs = [
        clf.classify(f, [f.gt_masks == int(k) for k in keys], p) for f, p in zip(frames, points, strict=True)
    ]
    for later in runs[1:]:
        assert [(lb.label, lb.confidence) for lb in later] == [(lb.label, lb.confidence) for lb in runs[0]]
    assert clf.recalled == 2 * len(keys)  # the later frames' objects were recognised as unmoved

    # deterministic: a fresh classifier on the same store labels the same mask and points the same way
    fresh = make_classifier(cfg, base_dir=tmp_path)
    assert fresh.classify(frames[0], [frames[0].gt_masks == int(k) for k in keys], points[0]) == runs[0]

    # a moved object is labelled afresh, not from memory
    moved = points[0].copy()
    mask = frames[0].gt_masks == int(keys[0])
    moved[mask] += np.array([0.05, 0.0, 0.0], np.float32)
    before = clf.recalled
    (lb,) = clf.classify(frames[0], [mask], moved)
    assert clf.recalled == before
    (fresh_lb,) = make_classifier(cfg, base_dir=tmp_path).classify(frames[0], [mask], moved)
    assert lb == fresh_lb
