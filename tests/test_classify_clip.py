"""The clip and clip+exemplar backends, with a tiny random open_clip model saved to disk and loaded back
through `make_classifier` (the application's path)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open_clip
import pytest
import torch

from core.config import Category, CellConfig, ClassificationConfig, VocabularyConfig
from core.errors import UserError
from core.frame import Frame, Intrinsics
from pipeline.classify import UNKNOWN, make_classifier
from pipeline.classify.clip import ClipClassifier, CombinedClassifier, mask_clip_input

TINY = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "patch_size": 8, "head_width": 16},
    "text_cfg": {"context_length": 16, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
}
H, W = 96, 128


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    """A tiny random open_clip model: its config JSON and its state dict, saved as a user would."""
    d = tmp_path_factory.mktemp("clip")
    (d / "tiny-test-clip.json").write_text(json.dumps(TINY))
    open_clip.add_model_config(d / "tiny-test-clip.json")
    torch.manual_seed(0)
    model = open_clip.create_model("tiny-test-clip")
    torch.save(model.state_dict(), d / "tiny.pt")
    return d


def config(backend="clip", categories=None, checkpoint="tiny.pt", min_confidence=0.0) -> CellConfig:
    cats = categories or [Category("box"), Category("can", ["a photo of a {}.", "a metal {}."])]
    return CellConfig(
        classification=ClassificationConfig(
            backend=backend,
            clip_model="tiny-test-clip.json",
            clip_checkpoint=checkpoint,
            min_confidence=min_confidence,
            top_k=2,
            exemplar_file="ex.json",
        ),
        vocabulary=VocabularyConfig(cats),
    )


def frame_with_objects() -> tuple[Frame, list[np.ndarray]]:
    rng = np.random.default_rng(1)
    color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 0.6, np.float32)
    masks = []
    for r0, c0, rgb in [(10, 10, (220, 20, 20)), (40, 70, (20, 200, 40)), (70, 100, (20, 30, 220))]:
        m = np.zeros((H, W), bool)
        m[r0 : r0 + 24, c0 : c0 + 26] = True
        color[m] = rgb
        depth[m] = 0.55
        masks.append(m)
    return Frame(color, depth, Intrinsics(W, H, 100.0, 100.0, W / 2, H / 2)), masks


def test_loads_from_disk_and_matches_open_clip(weights):
    clf = make_classifier(config(), base_dir=weights)
    assert isinstance(clf, ClipClassifier)
    saved = torch.load(weights / "tiny.pt")
    for k, v in clf.model.state_dict().items():
        assert torch.equal(v, saved[k]), k  # the weights on disk, not a fresh random init

    frame, masks = frame_with_objects()
    names, probs = clf.probabilities(frame, masks, frame.points_camera())
    assert names == ["box", "can"] and probs.shape == (3, 2)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-6)

    # the same numbers from open_clip's own forward pass and tokenizer
    tok = open_clip.get_tokenizer("tiny-test-clip")
    batch = clf.image_batch(frame.color, masks)
    with torch.no_grad():
        img, box_txt, scale = clf.model(batch, tok(["a photo of a box."]))
        can_txt = clf.model.encode_text(tok(["a photo of a can.", "a metal can."]), normalize=True).mean(0)
    text = torch.cat([box_txt, (can_txt / can_txt.norm())[None]])
    expected = (scale * img @ text.T).softmax(-1).numpy()
    np.testing.assert_allclose(probs, expected, rtol=1e-4, atol=1e-6)

    labels = clf.classify(frame, masks, frame.points_camera())
    for lb, row in zip(labels, probs, strict=True):
        assert lb.label == names[int(row.argmax())]
        assert [p for _, p in lb.top_k] == sorted(row, reverse=True)
        assert lb.confidence == pytest.approx(row.max())

    empty = np.zeros((H, W), bool)
    (lb,) = clf.classify(frame, [empty], frame.points_camera())
    assert (lb.label, lb.confidence, lb.top_k) == (UNKNOWN, 0.0, [])


def test_below_confidence_is_unknown(weights):
    clf = make_classifier(config(min_confidence=0.99), base_dir=weights)
    frame, masks = frame_with_objects()
    labels = clf.classify(frame, masks, frame.points_camera())
    assert all(lb.label == UNKNOWN for lb in labels)  # a random model is never 99 % sure of 2 classes
    assert all(0.5 <= lb.confidence < 0.99 for lb in labels)


def test_mask_clip_input_blanks_the_background():
    rng = np.random.default_rng(0)
    color = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    mask = np.zeros((60, 80), bool)
    yy, xx = np.mgrid[:60, :80]
    mask[(yy - 30) ** 2 + (xx - 70) ** 2 <= 15**2] = True  # a disc cut by the right border
    color[mask] = (10, 200, 90)
    fill = (0.48145466, 0.4578275, 0.40821073)
    side = int(np.ceil(30 * 1.2))  # the bounding box is 31 x 25 pixels, so no resampling at size 37
    crop, inside = mask_clip_input(color, mask, side + 1, fill)
    assert crop.shape == (side + 1, side + 1, 3) and crop.dtype == np.float32
    np.testing.assert_allclose(crop[0, 0], fill, atol=1e-6)  # outside the disc: the mean colour
    np.testing.assert_allclose(crop[side // 2, -1], fill, atol=1e-6)  # beyond the image border
    np.testing.assert_allclose(crop[side // 2, side // 2], np.array([10, 200, 90]) / 255, atol=1e-6)
    small, _ = mask_clip_input(color, mask, 16, fill)  # resized: background still exactly the fill colour
    np.testing.assert_allclose(small[0, 0], fill, atol=1e-6)
    # every random background value is gone: only the object colour, the fill and their blends remain
    obj = np.array([10, 200, 90]) / 255
    t = (small - np.asarray(fill)) / (obj - np.asarray(fill))
    assert np.allclose(t, t[..., :1], atol=1e-4)


def test_normalised_background_is_zero(weights):
    clf = make_classifier(config(), base_dir=weights)
    frame, masks = frame_with_objects()
    batch = clf.image_batch(frame.color, masks[:1]).numpy()
    assert batch.shape == (1, 3, 32, 32)
    assert np.abs(batch[0, :, 0, 0]).max() < 1e-6 and np.abs(batch[0, :, 16, 16]).max() > 0.5


def test_text_embeddings_cached_until_the_vocabulary_changes(weights):
    clf = make_classifier(config(), base_dir=weights)
    frame, masks = frame_with_objects()
    pts = frame.points_camera()
    clf.classify(frame, masks, pts)
    clf.classify(frame, masks, pts)
    assert clf.text_encodings == 1
    _, before = clf.text_embeddings()
    clf.set_vocabulary([Category("box"), Category("can"), Category("ball")])
    names, after = clf.text_embeddings()
    assert clf.text_encodings == 2 and names == ["box", "can", "ball"] and after.shape == (3, 32)
    np.testing.assert_allclose(after[0], before[0], atol=1e-6)
    assert not np.allclose(after[1], before[1])  # "can" lost its "a metal {}." prompt
    names, probs = clf.probabilities(frame, masks, pts)
    assert probs.shape == (3, 3) and clf.text_encodings == 2
    np.testing.assert_allclose(np.linalg.norm(after, axis=1), 1.0, atol=1e-5)


def test_clip_plus_exemplar_fusion(weights, tmp_path):
    (tmp_path / "tiny.pt").symlink_to(weights / "tiny.pt")
    (tmp_path / "tiny-test-clip.json").symlink_to(weights / "tiny-test-clip.json")
    clf = make_classifier(config("clip+exemplar"), base_dir=tmp_path)
    assert isinstance(clf, CombinedClassifier)
    frame, masks = frame_with_objects()
    pts = frame.points_camera()
    _, p_clip = clf.clip.probabilities(frame, masks, pts)
    _, fused = clf.probabilities(frame, masks, pts)
    np.testing.assert_allclose(fused, p_clip)  # nothing taught: CLIP alone

    clf.teach(frame, masks[0], pts, "can")
    assert (tmp_path / "ex.json").is_file()
    _, p_ex = clf.exemplar.probabilities(frame, masks, pts)
    _, fused = clf.probabilities(frame, masks, pts)
    np.testing.assert_allclose(fused.sum(axis=1), 1.0, atol=1e-9)
    assert p_ex[0, 1] > 0.9
    novel = 1 - p_ex[0, 1]
    assert fused[0, 1] == pytest.approx(0.5 * p_clip[0, 1] + 0.5 * (p_ex[0, 1] + novel * p_clip[0, 1]))
    assert clf.classify(frame, masks, pts)[0].label == "can"


def test_bad_checkpoints_give_one_clear_line(weights, tmp_path):
    with pytest.raises(UserError, match="clip_checkpoint is not set"):
        make_classifier(config(checkpoint=""), base_dir=weights)
    with pytest.raises(UserError, match=f"file not found: {tmp_path / 'missing.pt'}$"):
        make_classifier(config(checkpoint=str(tmp_path / "missing.pt")), base_dir=weights)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="junk.pt does not load as tiny-test-clip") as e:
        make_classifier(config(checkpoint=str(tmp_path / "junk.pt")), base_dir=weights)
    assert "\n" not in str(e.value)
    other = open_clip.create_model("tiny-test-clip").state_dict()
    other["visual.proj"] = torch.zeros(16, 32)
    torch.save(other, tmp_path / "mismatch.pt")
    with pytest.raises(UserError, match="mismatch.pt does not load as tiny-test-clip") as e:
        make_classifier(config(checkpoint=str(tmp_path / "mismatch.pt")), base_dir=weights)
    assert "\n" not in str(e.value)
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "partial.json").write_text('{"embed_dim": 32}')
    for bad in ("bad.json", "partial.json"):
        cfg = config()
        cfg.classification.clip_model = str(tmp_path / bad)
        with pytest.raises(UserError, match=f"{bad} is not an open_clip model config"):
            make_classifier(cfg, base_dir=weights)
    assert isinstance(make_classifier(config(), base_dir=weights), ClipClassifier)  # registry unharmed
    cfg = config()
    cfg.classification.clip_model = "no-such-model"
    with pytest.raises(UserError, match="'no-such-model' is not an open_clip architecture"):
        make_classifier(cfg, base_dir=weights)


@pytest.fixture
def no_network(monkeypatch):
    """Any attempt to open a network connection fails the test."""
    import socket

    def refuse(*args, **kwargs):
        raise AssertionError(f"network access attempted: {args}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


def hub_cache(root: Path, repo: str, files: dict[str, bytes | Path]) -> Path:
    """A Hugging Face hub cache entry as the hub's client writes it: models--org--name/refs/main and
    snapshots/<commit>/<files>. Returns the snapshot folder."""
    entry = root / ("models--" + repo.replace("/", "--"))
    commit = "0123456789abcdef0123456789abcdef01234567"
    snap = entry / "snapshots" / commit
    snap.mkdir(parents=True)
    (entry / "refs").mkdir()
    (entry / "refs" / "main").write_text(commit)
    for name, content in files.items():
        if isinstance(content, Path):
            (snap / name).write_bytes(content.read_bytes())
        else:
            (snap / name).write_bytes(content)
    return snap


@pytest.mark.parametrize(
    ("tag", "repo"),
    [
        ("laion2b_s34b_b79k", "laion/CLIP-ViT-B-32-laion2B-s34B-b79K"),
        ("openai", "timm/vit_base_patch32_clip_224.openai"),
    ],
)
def test_pretrained_tags_resolve_from_the_cache_only(tmp_path, no_network, tag, repo):
    from pipeline.classify.clip import cached_pretrained

    tag_cfg = open_clip.get_pretrained_cfg("ViT-B-32", tag)
    with pytest.raises(UserError, match=f"pretrained '{tag}' of ViT-B-32 is not in {tmp_path}") as e:
        cached_pretrained("ViT-B-32", tag, tag_cfg, str(tmp_path))
    assert "never downloaded" in str(e.value) and "\n" not in str(e.value)
    # an open_clip tag is not a file path any more: the message names the cache, not a missing file
    cfg = CellConfig(
        classification=ClassificationConfig(backend="clip", clip_checkpoint=tag, clip_cache_dir=str(tmp_path))
    )
    with pytest.raises(UserError, match="is not in"):
        make_classifier(cfg)
    snap = hub_cache(tmp_path, repo, {"open_clip_pytorch_model.bin": b"weights"})
    assert cached_pretrained("ViT-B-32", tag, tag_cfg, str(tmp_path)) == snap / "open_clip_pytorch_model.bin"
    (snap / "open_clip_model.safetensors").write_bytes(b"safer")  # preferred, as open_clip does
    assert cached_pretrained("ViT-B-32", tag, tag_cfg, str(tmp_path)) == snap / "open_clip_model.safetensors"


def test_a_tiny_models_pretrained_tag_loads_offline(weights, tmp_path, monkeypatch, no_network):
    from open_clip import pretrained

    monkeypatch.setitem(
        pretrained._PRETRAINED,
        "tiny-test-clip",
        {
            "testtag": pretrained._pcfg(
                hf_hub="test-org/tiny-test-clip/", mean=(0.5, 0.5, 0.5), std=(0.25,) * 3
            )
        },
    )
    hub_cache(
        tmp_path / "cache", "test-org/tiny-test-clip", {"open_clip_pytorch_model.bin": weights / "tiny.pt"}
    )
    cfg = config(checkpoint="testtag")
    cfg.classification.clip_cache_dir = "cache"
    (tmp_path / "tiny-test-clip.json").write_text(json.dumps(TINY))
    clf = make_classifier(cfg, base_dir=tmp_path)
    assert isinstance(clf, ClipClassifier)
    saved = torch.load(weights / "tiny.pt")
    assert all(torch.equal(v, saved[k]) for k, v in clf.model.state_dict().items())
    assert clf.clip.mean == (0.5, 0.5, 0.5) and clf.clip.std == (0.25, 0.25, 0.25)  # the tag's preprocessing


def test_hugging_face_tokenizers_load_from_the_local_cache_only(weights, tmp_path, no_network):
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {
        t: i
        for i, t in enumerate(["[PAD]", "[UNK]", "[CLS]", "[SEP]", "a", "photo", "of", "box", "can", "."])
    }
    backend = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    backend.pre_tokenizer = pre_tokenizers.Whitespace()
    fast = PreTrainedTokenizerFast(
        tokenizer_object=backend, pad_token="[PAD]", unk_token="[UNK]", cls_token="[CLS]", sep_token="[SEP]"
    )
    hf = json.loads(json.dumps(TINY))
    hf["text_cfg"].update(vocab_size=64, hf_tokenizer_name="test-org/tiny-tok")
    (tmp_path / "tiny-hf-tok.json").write_text(json.dumps(hf))
    open_clip.add_model_config(tmp_path / "tiny-hf-tok.json")
    torch.save(open_clip.create_model("tiny-hf-tok").state_dict(), tmp_path / "hf.pt")
    cfg = config(checkpoint="hf.pt")
    cfg.classification.clip_model = "tiny-hf-tok.json"
    cfg.classification.clip_cache_dir = "cache"
    with pytest.raises(UserError, match="tokenizer 'test-org/tiny-tok' is not in .*cache") as e:
        make_classifier(cfg, base_dir=tmp_path)
    assert "never downloaded" in str(e.value) and "\n" not in str(e.value)

    snap = hub_cache(tmp_path / "cache", "test-org/tiny-tok", {"config.json": b"{}"})
    fast.save_pretrained(snap)
    clf = make_classifier(cfg, base_dir=tmp_path)
    assert isinstance(clf, ClipClassifier)
    assert clf.clip.tokenizer(["a photo of a box ."])[0, :6].tolist() == [4, 5, 6, 4, 7, 9]
    frame, masks = frame_with_objects()
    names, probs = clf.probabilities(frame, masks, frame.points_camera())
    assert names == ["box", "can"] and np.allclose(probs.sum(axis=1), 1.0)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_without_a_gpu_is_one_line(weights):
    cfg = config()
    cfg.classification.device = "cuda"
    with pytest.raises(
        UserError, match="classification.device = 'cuda', but this machine has no usable CUDA GPU"
    ) as e:
        make_classifier(cfg, base_dir=weights)
    assert "\n" not in str(e.value)
    cfg.classification.device = "gpu0"
    with pytest.raises(UserError, match="'gpu0' is not a torch device"):
        make_classifier(cfg, base_dir=weights)
