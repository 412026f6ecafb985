"""Frozen pretrained features: shapes, the preprocessing, the disk cache and its key, the ResNet-50 path."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import mgvn.features as features
from mgvn.features import BACKBONES, ResNet50, features_path, preprocess, scene_features


def tiny(scene, states, name=None):
    """A SceneGraph holding only ``states`` of ``scene``'s views (the features read nothing else)."""
    return dataclasses.replace(scene, name=name or scene.name, observations=scene.observations[states])


@pytest.fixture
def four(bathroom):
    return tiny(bathroom, [0, 5, 17, 40])


@pytest.fixture(autouse=True)
def fresh_memo():
    features._MEMO.clear()
    yield
    features._MEMO.clear()


def test_preprocess_resizes_and_normalises(bathroom):
    x = preprocess(bathroom.observations[:2])
    assert x.shape == (2, 3, 224, 224) and x.dtype == torch.float32
    grey = np.full((1, 84, 84, 3), 127, np.uint8)  # EfficientNet-Lite: (x - 127) / 128
    assert torch.allclose(preprocess(grey), torch.full((1, 3, 224, 224), 0.0), atol=1e-6)
    white = preprocess(np.full((1, 84, 84, 3), 255, np.uint8), "resnet50")[0, :, 0, 0]
    assert torch.allclose(white, (1 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225]))


def test_efficientnet_features_shape_and_cache(four, tmp_path, monkeypatch):
    f = scene_features(four, cache_dir=tmp_path, batch_size=3)  # two batches
    assert f.shape == (4, 1280) and f.dtype == np.float32 and np.isfinite(f).all()
    assert (f >= 0).all() and f.std(0).mean() > 0  # pooled ReLU6 maps, varying across views
    assert not f.flags.writeable
    path = features_path(four, cache_dir=tmp_path)
    assert path.exists() and "efficientnet-lite0" in path.name and four.name in path.name

    calls = []
    monkeypatch.setattr(features, "compute_features", lambda *a, **k: calls.append(a) or np.zeros((4, 1280), np.float32))
    features._MEMO.clear()
    again = scene_features(four, cache_dir=tmp_path)  # from disk: not recomputed
    assert calls == [] and np.array_equal(again, f)
    assert scene_features(four, cache_dir=tmp_path) is again  # and then from memory


def test_batch_size_does_not_change_the_features(four):
    a = features.compute_features(four, batch_size=4)
    b = features.compute_features(four, batch_size=1)
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_a_damaged_cache_file_is_recomputed(four, tmp_path, monkeypatch):
    path = features_path(four, cache_dir=tmp_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, np.zeros((3, 7), np.float32))  # wrong shape
    monkeypatch.setattr(features, "compute_features", lambda *a, **k: np.ones((4, 1280), np.float32))
    assert (scene_features(four, cache_dir=tmp_path) == 1).all()
    assert np.load(path).shape == (4, 1280)


def test_the_key_differs_by_scene_and_by_backbone(bathroom, tmp_path):
    a, b = tiny(bathroom, [0, 1, 2]), tiny(bathroom, [3, 4, 5])
    renamed = tiny(bathroom, [0, 1, 2], name="Other-0")
    weights = tmp_path / "r50.pth"
    torch.save(ResNet50().state_dict(), weights)
    keys = {features_path(a, cache_dir=tmp_path), features_path(b, cache_dir=tmp_path),
            features_path(renamed, cache_dir=tmp_path),
            features_path(a, "resnet50", weights, cache_dir=tmp_path)}
    assert len(keys) == 4
    assert features_path(tiny(bathroom, [0, 1, 2]), cache_dir=tmp_path) == features_path(a, cache_dir=tmp_path)
    other = tmp_path / "r50b.pth"
    torch.manual_seed(1)
    torch.save(ResNet50().state_dict(), other)  # other weights, other key
    assert features_path(a, "resnet50", other, cache_dir=tmp_path) != features_path(a, "resnet50", weights,
                                                                                    cache_dir=tmp_path)


def test_resnet50_from_a_state_dict_file(bathroom, tmp_path):
    torch.manual_seed(0)
    net = ResNet50()
    assert sum(p.numel() for p in net.parameters()) == 25_557_032  # torchvision's resnet50
    weights = tmp_path / "resnet50.pth"
    torch.save({f"module.{k}": v for k, v in net.state_dict().items()}, weights)  # a DataParallel checkpoint
    two = tiny(bathroom, [0, 9])
    f = scene_features(two, "resnet50", weights, cache_dir=tmp_path)
    assert f.shape == (2, BACKBONES["resnet50"].dim) == (2, 2048) and f.dtype == np.float32
    with torch.inference_mode():
        want = net.eval().extract_features(preprocess(two.observations, "resnet50")).numpy()
    np.testing.assert_allclose(f, want, rtol=1e-4, atol=1e-5)


def test_bad_arguments_raise(four, tmp_path):
    with pytest.raises(ValueError, match="unknown backbone 'vgg16'"):
        scene_features(four, "vgg16", cache_dir=tmp_path)
    with pytest.raises(ValueError, match="needs weights_path"):
        scene_features(four, "resnet50", cache_dir=tmp_path)
    with pytest.raises(FileNotFoundError, match="not found"):
        scene_features(four, "resnet50", tmp_path / "missing.pth", cache_dir=tmp_path)
    bad = tmp_path / "bad.pth"
    torch.save({"conv1.weight": torch.zeros(1)}, bad)
    with pytest.raises(ValueError, match="not a torchvision ResNet-50 state dict"):
        scene_features(four, "resnet50", bad, cache_dir=tmp_path)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot be read as a state dict"):
        scene_features(four, "resnet50", junk, cache_dir=tmp_path)
    with pytest.raises(TypeError, match="SceneGraph"):
        scene_features(np.zeros((2, 84, 84, 3), np.uint8))


def test_pretrained_features_read_out_the_pose_better_than_pixels(bathroom):
    # a linear read-out on states it never saw, Bathroom (measured: position R^2 0.47, heading 0.84; pixels -0.02,
    # 0.56). In the Bedroom pixels do better (0.37, 0.83), the features still more (0.69, 0.90).
    # 180 views through EfficientNet-Lite0: about 10 s once per machine, then the disk cache.
    f = scene_features(bathroom)
    pre = features.probe_pose(f, bathroom)
    pix = features.probe_pose(bathroom.observations.reshape(bathroom.num_states, -1).astype(np.float32), bathroom)
    assert pre["heading_accuracy"] > 0.7 and pre["position_r2"] > 0.3
    assert pix["position_r2"] < 0.1 and pre["heading_accuracy"] > pix["heading_accuracy"] + 0.15
