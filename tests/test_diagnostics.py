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
