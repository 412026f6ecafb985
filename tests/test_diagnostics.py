"""Feature health: dead units counted on constructed networks."""

import numpy as np
import pytest
import torch

from mgvn.diagnostics import feature_health
from mgvn.nets import MultigoalNet


def _views(n=6, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(n, 84, 84, 3), dtype=np.uint8)


def test_all_encoder_units_dead_when_biases_push_them_below_zero():
    torch.manual_seed(0)
    net = MultigoalNet()
    with torch.no_grad():
        net.encoder.fc.weight.zero_()
        net.encoder.fc.bias.fill_(-1.0)  # f = relu(-1) = 0 on every view
    h = feature_health(net, _views(), [0, 1])
    assert h["encoder_dead"] == 1.0 and h["encoder_mean"] == 0.0


def test_counts_exactly_the_silenced_units():
    torch.manual_seed(0)
    net = MultigoalNet()
    with torch.no_grad():
        net.encoder.fc.weight.zero_()
        net.encoder.fc.bias.fill_(1.0)
        net.encoder.fc.bias[:64] = -1.0  # 64 of 256 units off everywhere, the rest on
    h = feature_health(net, _views(), [2])
    assert h["encoder_dead"] == pytest.approx(64 / 256)
    assert h["encoder_mean"] == pytest.approx(192 / 256)


def test_uniform_policy_has_max_prob_one_third():
    torch.manual_seed(0)
    net = MultigoalNet()
    with torch.no_grad():
        net.policy.weight.zero_()
        net.policy.bias.zero_()
    assert feature_health(net, _views(), [0, 3])["policy_max_prob"] == pytest.approx(1 / 3)


def test_bad_goals_are_refused():
    net = MultigoalNet()
    with pytest.raises(ValueError, match="goals"):
        feature_health(net, _views(4), [4])
    with pytest.raises(ValueError, match="observations"):
        feature_health(net, np.zeros((4, 84, 84), np.uint8), [0])


def test_trace_training_records_one_row_per_window(tmp_path):
    from mgvn.a3c import A3CConfig
    from mgvn.diagnostics import trace_training
    from mgvn.scenes.graph import build_graph
    from mgvn.scenes.spec import small_room

    room = build_graph(small_room(4, 3, 0))
    cfg = A3CConfig(scene="Small", num_goals=2, method="invdm", num_workers=1, envs_per_worker=4,
                    total_frames=400, checkpoint_every=10 ** 9)
    rows = trace_training(cfg, every_frames=200, scene=room)
    assert [r["frames"] for r in rows] == [200, 400]
    assert all(0 <= r["invdm_acc"] <= 1 and 0 < r["entropy"] <= np.log(3) + 1e-6 for r in rows)
    assert {"encoder_dead", "h_a_dead", "grad_norm", "episodes_per_2000_frames"} <= set(rows[0])
    a3c = trace_training(dataclasses_replace(cfg, method="a3c"), every_frames=400, scene=room)
    assert len(a3c) == 1 and a3c[0]["invdm_acc"] is None
    with pytest.raises(ValueError, match="every_frames"):
        trace_training(cfg, every_frames=0, scene=room)


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_diagnose_command_writes_a_trace_with_provenance(tmp_path):
    import json

    from mgvn.__main__ import main

    assert main(["diagnose", "--scene", "Bathroom", "--method", "a3c", "--frames", "160", "--workers", "1",
                 "--envs-per-worker", "4", "--every", "80", "--init", "pytorch", "--global-clip",
                 "--out", str(tmp_path), "--name", "t"]) == 0
    d = json.loads((tmp_path / "t.json").read_text())
    assert len(d["trace"]) == 2 and d["config"]["init"] == "pytorch" and not d["config"]["clip_per_part"]
    assert d["provenance"]["torch"]


def test_the_gradient_trace_shows_the_joint_clip_shrinking_a3c_and_the_separate_update_not():
    from mgvn.a3c import A3CConfig
    from mgvn.diagnostics import trace_gradients

    base = dict(scene="Bathroom", num_goals=2, num_workers=1, envs_per_worker=4, total_frames=800, seed=0)
    joint = trace_gradients(A3CConfig(method="invdm", invdm_update="joint", invdm_coef=10.0, **base), every_frames=400)
    separate = trace_gradients(A3CConfig(method="invdm", invdm_update="separate", **base), every_frames=400)
    alone = trace_gradients(A3CConfig(method="a3c", **base), every_frames=400)
    assert [r["frames"] for r in joint] == [400, 800] and all(r["updates"] == 20 for r in joint)
    # weight 10: the InvDM's trunk gradient dwarfs A3C's, and one clip of the sum scales A3C's down with it
    assert all(r["invdm_norm"] > 10 * r["a3c_norm"] and r["a3c_clip_scale"] < 0.5 for r in joint)
    assert all(r["a3c_step_ratio"] < 0.5 for r in joint)
    for rows in (separate, alone):  # A3C's step is the one it makes on its own
        assert all(r["a3c_step_ratio"] == pytest.approx(1.0) for r in rows)
    assert all(r["invdm_norm"] == 0 and r["invdm_step"] == 0 for r in alone)
    assert all(r["invdm_step"] > 0 for r in separate)
    with pytest.raises(ValueError, match="num_workers must be 1"):
        trace_gradients(A3CConfig(method="invdm", num_workers=2))
