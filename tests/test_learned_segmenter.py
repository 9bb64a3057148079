"""The learned segmenter: its input at a fixed metric scale, the training targets and augmentation, the
grouping of ideal outputs, a few training steps with resume on tiny frames, loading through the cell file,
and the shipped weights on sparse synthetic bins (a robust floor, not the exact figures of docs/models.md)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from core.config import CellConfig, load_config
from core.errors import UserError
from core.frame import save_frame
from pipeline.fusion import prepare
from pipeline.metrics import segmentation_counts
from pipeline.segment import make_segmenter
from pipeline.segment.learned import (
    HEIGHT_MIN_M,
    HEIGHT_STEP_M,
    OFFSET_UNIT,
    LearnedSegmenter,
    NetInput,
    UNet,
    default_checkpoint,
    frame_input,
    group,
    save_model,
)
from pipeline.segment.region import mask_region
from pipeline.segment.training import (
    HEAT_THRESHOLDS,
    TrainSettings,
    calibrate_model,
    flip_turn,
    loss_terms,
    sample,
    targets,
    total_loss,
    train,
)
from pipeline.synthetic import default_intrinsics as intrinsics
from pipeline.synthetic import look_down_pose, random_objects, render, synthetic_scene

CFG = CellConfig()


def test_the_input_has_the_same_metric_scale_from_any_height():
    objects = random_objects(6, 3)
    sizes = []
    for h in (0.5, 1.0):
        frame = render(objects, intrinsics(640, 576), look_down_pose(h), noise_m=0.0005, seed=3)
        net = frame_input(frame, CFG.workspace, 600.0)
        sizes.append(net.x.shape[:2])
        assert net.x.dtype == np.uint8 and net.x.shape[2] == 10
        # the floor reads height 0 (code 1 + 0.02 / 0.002) and its normal faces the camera
        floor = (frame.gt_masks == 0) & frame.valid
        y0, y1, x0, x1 = net.roi
        small = cv2.resize(
            floor[y0:y1, x0:x1].astype(np.uint8), net.x.shape[1::-1], interpolation=cv2.INTER_NEAREST
        )
        small = cv2.erode(small, np.ones((5, 5), np.uint8)).astype(bool)
        code = np.median(net.x[..., 9][small])
        assert abs(code - (1 - HEIGHT_MIN_M / HEIGHT_STEP_M)) <= 2
        assert np.median(net.x[..., 8][small]) <= 3  # n_z = -1: toward the camera
    # the workspace (0.58 x 0.38 m) spans about 0.58 m x 600 px/m at both heights
    assert abs(sizes[0][1] - sizes[1][1]) <= 0.06 * sizes[0][1]
    assert 330 <= sizes[0][1] <= 400


def test_targets_point_every_pixel_at_its_objects_centre():
    y = np.zeros((60, 80), np.uint8)
    y[10:30, 10:40] = 1
    y[35:55, 45:75] = 2
    t = targets(y)
    assert t.shape == (6, 60, 80)
    np.testing.assert_array_equal(t[0], y > 0)
    for k, (cy, cx) in ((1, (19.5, 24.5)), (2, (44.5, 59.5))):
        rows, cols = np.nonzero(y == k)
        np.testing.assert_allclose(rows + t[3][y == k] * OFFSET_UNIT, cy, atol=1e-4)
        np.testing.assert_allclose(cols + t[4][y == k] * OFFSET_UNIT, cx, atol=1e-4)
        assert t[2][y == k].max() > 0.95  # the heat peaks at the centre
        assert 0.9 <= t[5][y == k].max() <= 1.0 and t[5][y == k].min() > 0
    assert not t[2][y == 0].any() and not t[3:][:, y == 0].any()
    # the boundary marks object pixels next to another id, and nothing inside
    assert t[1][10, 20] == 1 and t[1][20, 25] == 0 and t[1][0, 0] == 0


def test_mirrors_and_turns_carry_the_normals_with_the_image():
    """A field of normals pointing away from the image centre looks the same after any mirror or turn, but
    only if the normals' x and y turn with the pixels."""
    n = 48
    r, c = np.mgrid[0:n, 0:n]
    dx, dy = c - (n - 1) / 2, r - (n - 1) / 2
    length = np.hypot(dx, dy)
    x = np.zeros((n, n, 10), np.uint8)
    x[..., 6] = np.round((dx / length + 1) * 127.5)
    x[..., 7] = np.round((dy / length + 1) * 127.5)
    y = (r < 10).astype(np.uint8)
    for lr in (False, True):
        for tb in (False, True):
            for turns in range(4):
                xx, yy = flip_turn(x, y, lr, tb, turns)
                assert np.abs(xx[..., 6:8].astype(int) - x[..., 6:8]).max() <= 1
                assert yy.sum() == y.sum()
    xx, yy = flip_turn(x, y, False, False, 1)  # a quarter turn counter-clockwise: the top goes left
    assert yy[:, :10].all() and not yy[:, 10:].any()


def ideal_outputs(y: np.ndarray) -> torch.Tensor:
    """What a perfect network would output for the ids y (logits where the output is a probability)."""
    t = torch.from_numpy(targets(y))
    out = t.clone()
    out[0] = (t[0] - 0.5) * 40
    out[1] = (t[1] - 0.5) * 40
    out[5] = (t[5] - 0.5) * 40
    return out


@pytest.mark.parametrize("grouping", ["offsets", "watershed", "boundary"])
def test_grouping_recovers_the_objects_from_ideal_outputs(grouping):
    y = np.zeros((90, 120), np.uint8)
    cv2.circle(y, (30, 30), 18, 1, -1)
    y[20:70, 55:75] = 2  # touching the disc's neighbour below
    cv2.rectangle(y, (80, 40), (115, 85), 3, -1)
    y[60:88, 5:45] = 4
    net = NetInput(np.zeros((90, 120, 10), np.uint8), (0, 90, 0, 120), 1.0)
    ids = group(ideal_outputs(y), net, (90, 120), np.ones((90, 120), bool), 20, grouping)
    assert segmentation_counts(y.astype(np.uint16), ids, 20) == (4, 4)
    for k in range(1, 5):  # every object is exactly one mask
        assert len(np.unique(ids[y == k])) == 1
    # and the workspace restricts the masks
    ws = np.ones((90, 120), bool)
    ws[:, :50] = False
    ids = group(ideal_outputs(y), net, (90, 120), ws, 20, grouping)
    assert not ids[:, :50].any() and ids.max() == 2


@pytest.mark.parametrize("holes", [0.0, 0.4])
def test_ideal_outputs_segment_every_object_of_a_frame_even_over_depth_holes(holes):
    """The whole inference path (input, scale, crop, grouping, mask region) with a network that outputs
    the training targets of the frame's true masks must segment every object, also where a dark or
    shiny surface left the depth without readings (the masks then cover pixels the workspace lacks)."""
    frame = synthetic_scene(8, 21)
    rng = np.random.default_rng(0)
    gt = frame.gt_masks
    depth = frame.depth.copy()
    for k in np.unique(gt[gt > 0]):  # blocks of holes over a share of every object
        rr, cc = np.nonzero(gt == k)
        for _ in range(int(holes * rr.size / 36)):
            j = int(rng.integers(rr.size))
            depth[rr[j] - 3 : rr[j] + 3, cc[j] - 3 : cc[j] + 3] = 0.0
    frame = dataclasses.replace(frame, depth=depth)
    seg = LearnedSegmenter(CFG.segmentation, Path("unused"), UNet((4, 8)), {"ppm": 600.0})

    def ideal(net: NetInput) -> torch.Tensor:
        y0, y1, x0, x1 = net.roi
        labels = cv2.resize(
            gt[y0:y1, x0:x1].astype(np.uint8), net.x.shape[1::-1], interpolation=cv2.INTER_NEAREST
        )
        return ideal_outputs(labels)

    seg.forward = ideal  # type: ignore[method-assign]
    prep = prepare(frame, CFG.workspace)
    assert holes == 0 or (~prep.valid & (gt > 0)).sum() > 0.25 * (gt > 0).sum()
    ids = seg.segment(frame, prep.fused, prep.valid, prep.workspace, grouping="offsets")
    n_s, n_o = segmentation_counts(gt, ids, CFG.segmentation.min_area_px)
    assert n_o >= 7 and n_s == n_o


def test_the_mask_region_adds_the_depth_holes_inside_the_workspace_outline_only():
    valid = np.ones((60, 80), bool)
    valid[20:30, 30:40] = False  # a hole inside the bin
    valid[0:5, 0:5] = False  # a hole outside it
    workspace = np.zeros((60, 80), bool)
    workspace[10:50, 15:70] = True
    workspace &= valid
    region = mask_region(workspace, valid)
    assert region[20:30, 30:40].all() and region[workspace].all()
    assert not region[0:5, 0:5].any() and region.sum() == 40 * 55
    assert not mask_region(np.zeros_like(valid), valid).any()


def test_every_loss_term_falls_when_trained_together():
    """No term may drown the others in the shared features: 80 steps on 8 fixed crops bring the
    foreground's BCE under 0.8 of its start (0.34 alone; with the heat weighted 100 it stayed at 0.9, and the
    first full-size training learned nothing) and the offsets' L1 under 0.4 of its start."""
    rng = np.random.default_rng(0)
    xs, ts = [], []
    for s in range(4):
        frame = synthetic_scene(12, s)
        net = frame_input(frame, CFG.workspace, 300.0)
        y0, y1, x0, x1 = net.roi
        labels = cv2.resize(
            frame.gt_masks[y0:y1, x0:x1].astype(np.uint8), net.x.shape[1::-1], interpolation=cv2.INTER_NEAREST
        )
        for _ in range(2):
            xc, yc = sample(net.x, labels, 64, rng)
            xs.append(xc.transpose(2, 0, 1))
            ts.append(targets(yc))
    x, t = torch.from_numpy(np.stack(xs)).float(), torch.from_numpy(np.stack(ts))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        model = UNet((8, 16, 32))
        opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
        with torch.no_grad():
            first = {k: float(v) for k, v in loss_terms(model(x), t).items()}
        for _ in range(80):
            loss = total_loss(loss_terms(model(x), t))
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            last = {k: float(v) / first[k] for k, v in loss_terms(model(x), t).items()}
    finally:
        torch.set_num_threads(threads)
    assert last["foreground"] < 0.8 and last["offset"] < 0.4 and last["heat"] < 0.5


def tiny_frames(root: Path, seeds: range) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for s in seeds:
        save_frame(synthetic_scene(5, s, width=160, height=144), root / f"frame_{s:06d}")
    return root


def test_a_few_training_steps_resume_and_write_a_model_the_cell_file_loads(tmp_path):
    data = tiny_frames(tmp_path / "train", range(0, 4))
    val = tiny_frames(tmp_path / "val", range(50, 52))
    out = tmp_path / "model"
    settings = TrainSettings(epochs=1, batch=2, crop=48, widths=(4, 8), val_frames=2, ppm=150.0)
    first = train(data, out, settings, val, progress=False, max_steps=1)
    assert first == {"step": 1, "epoch": 0} and (out / "checkpoint.pt").is_file()
    assert not (out / "model.pt").exists()
    record = train(data, out, settings, val, progress=False)  # resumes at step 1 and finishes the epoch
    assert record["epoch"] == 1 and record["step"] == 2
    assert record["val_offsets"]["all"]["objects"] > 0 and record["heat_threshold"] in HEAT_THRESHOLDS
    log = (out / "train.log").read_text()
    assert "resumed at epoch 1, step 1 of 2" in log and "epoch 1/1" in log
    history = json.loads((out / "history.json").read_text())
    assert len(history["epochs"]) == 1
    curve = cv2.imread(str(out / "curve.png"))
    assert curve is not None and curve.shape[1] > curve.shape[0]
    # the heat threshold chosen on validation frames goes into the model file
    calibration = calibrate_model(out / "model.pt", val, 2)
    assert calibration["heat_threshold"] in HEAT_THRESHOLDS and calibration["frames"] == 2
    assert torch.load(out / "model.pt", weights_only=True)["meta"]["calibration"] == calibration
    # a rerun of a finished training changes nothing
    assert train(data, out, settings, val, progress=False)["step"] == 2

    (tmp_path / "cell.toml").write_text(
        '[segmentation]\nbackend = "learned"\nlearned_checkpoint = "model/model.pt"\n'
    )
    seg = make_segmenter(load_config(tmp_path / "cell.toml"))
    assert isinstance(seg, LearnedSegmenter) and seg.model.widths == (4, 8) and seg.ppm == 150.0
    frame = synthetic_scene(5, 7, width=160, height=144)
    prep = prepare(frame, CFG.workspace)
    ids = seg.segment(frame, prep.fused, prep.valid, prep.workspace)
    assert (
        ids.dtype == np.uint16
        and ids.shape == frame.shape
        and not ids[~mask_region(prep.workspace, prep.valid)].any()
    )

    with pytest.raises(UserError, match="trained with other settings"):
        train(data, out, TrainSettings(epochs=1, batch=2, crop=64, widths=(4, 8), ppm=150.0), progress=False)
    # another --epochs goes on from the checkpoint (a longer schedule)
    longer = dataclasses.replace(settings, epochs=2)
    assert train(data, out, longer, val, progress=False)["step"] == 4
    assert "--epochs 1 -> 2: the schedule now ends at step 4" in (out / "train.log").read_text()

    # a warm restart from the model file: its weights, a fresh optimiser
    warm = TrainSettings(epochs=1, batch=2, crop=48, widths=(4, 8), ppm=150.0, init=str(out / "model.pt"))
    assert train(data, tmp_path / "warm", warm, progress=False, max_steps=1)["step"] == 1
    assert "starting from the weights of" in (tmp_path / "warm" / "train.log").read_text()
    with pytest.raises(UserError, match="other widths or channels"):
        other = dataclasses.replace(warm, widths=(4, 8, 16))
        train(data, tmp_path / "warm2", other, progress=False, max_steps=1)


def test_the_held_out_split_is_never_trained_on(tmp_path):
    data = tiny_frames(tmp_path / "test", range(0, 1))
    (data / "manifest.json").write_text(json.dumps({"split": "test"}))
    with pytest.raises(UserError, match="held-out test split"):
        train(data, tmp_path / "m", TrainSettings(epochs=1), progress=False)
    (data / "manifest.json").unlink()
    (data / "frame_000000" / "scene.json").write_text(json.dumps({"split": "test"}))
    with pytest.raises(UserError, match="belongs to the held-out test split"):
        train(data, tmp_path / "m", TrainSettings(epochs=1), progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no frame with ground truth"):
        train(tmp_path / "empty", tmp_path / "m2", TrainSettings(epochs=1), progress=False)


def test_a_missing_or_foreign_model_file_is_one_line(tmp_path):
    cfg = CellConfig()
    cfg.segmentation.backend = "learned"
    cfg.segmentation.learned_checkpoint = str(tmp_path / "nowhere.pt")
    with pytest.raises(UserError, match="learned_checkpoint: file not found"):
        make_segmenter(cfg)
    torch.save({"something": 1}, tmp_path / "foreign.pt")
    cfg.segmentation.learned_checkpoint = str(tmp_path / "foreign.pt")
    with pytest.raises(UserError, match="does not load: not a model file") as e:
        make_segmenter(cfg)
    assert "\n" not in str(e.value)
    save_model(tmp_path / "ok.pt", UNet((4, 8)), {"ppm": 500.0})
    cfg.segmentation.learned_checkpoint = str(tmp_path / "ok.pt")
    assert make_segmenter(cfg).ppm == 500.0


@pytest.mark.skipif(not default_checkpoint().is_file(), reason="the shipped weights are not in this checkout")
def test_the_shipped_model_segments_sparse_synthetic_bins():
    """A generator it was never trained on (ray-cast primitives, Gaussian noise): most objects of sparse
    bins must come out whole. The measured figures are in docs/models.md; this is a floor."""
    cfg = CellConfig()
    cfg.segmentation.backend = "learned"
    seg = make_segmenter(cfg)
    good = total = 0
    for seed in (11, 12, 13):
        frame = synthetic_scene(8, seed)
        prep = prepare(frame, cfg.workspace)
        ids = seg.segment(frame, prep.fused, prep.valid, prep.workspace)
        assert not ids[~mask_region(prep.workspace, prep.valid)].any()
        n_s, n_o = segmentation_counts(frame.gt_masks, ids, cfg.segmentation.min_area_px)
        good, total = good + n_s, total + n_o
    assert total >= 22 and good / total >= 0.8


def test_folding_the_batch_norms_keeps_the_outputs():
    from pipeline.segment.learned import fuse_batch_norms

    torch.manual_seed(0)
    model = UNet((4, 8, 16))
    model.train()
    with torch.no_grad():  # batch statistics away from the initial 0 / 1
        for _ in range(3):
            model(torch.rand(2, 10, 40, 48) * 255)
    model.eval()
    x = torch.rand(1, 10, 40, 48) * 255
    with torch.no_grad():
        before = model(x)
        after = fuse_batch_norms(model)(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    torch.testing.assert_close(after, before, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("threads", [1, 0])
def test_the_forward_pass_and_grouping_run_with_cpu_threads_and_put_torchs_setting_back(threads):
    cfg = dataclasses.replace(CFG.segmentation, cpu_threads=threads)
    seg = LearnedSegmenter(cfg, Path("unused"), UNet((4, 8)), {"ppm": 600.0})
    seen: list[int] = []
    conv = seg.model.forward

    def counting(x: torch.Tensor) -> torch.Tensor:
        seen.append(torch.get_num_threads())
        return conv(x)

    seg.model.forward = counting  # type: ignore[method-assign]
    frame = synthetic_scene(6, seed=1)
    prep = prepare(frame, CFG.workspace)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        seg.segment(frame, prep.fused, prep.valid, prep.workspace)
        assert seen == [threads or 2]  # 0: torch's own setting
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
