"""ICM (Pathak et al. 2017): shapes, preprocessing, bonus and losses against hand-computed values, gradients."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from mgvn.a3c import A3CConfig, SharedRMSprop, load_checkpoint, train
from mgvn.baselines.icm import (ICM, ICMConfig, combined_reward, icm_loss, icm_losses, intrinsic_reward,
                                rollout_losses)


def views(*grey_levels):
    """``(B, 84, 84, 3) uint8`` views, each of one uniform grey level."""
    return torch.tensor(grey_levels, dtype=torch.uint8).view(-1, 1, 1, 1).expand(-1, 84, 84, 3).contiguous()


def tiny_icm() -> ICM:
    """An ICM on 1x1 grey views with two features ``phi = (m, 2m)``, ``m`` the view's mean level in [0, 1].

    On a 1x1 input each 3x3 convolution (padding 1) sees only its centre tap, and ELU is the
    identity on positive values. Forward model: ``h = relu(phi_1, phi_2 + a)``,
    ``f = (h_1 + 0.1, h_2)``. Inverse model: ``h = relu(phi_t,1 - phi_t+1,1, phi_t+1,1 - phi_t,1)``,
    ``logits = (h_1, h_2, 0)``.
    """
    icm = ICM(ICMConfig(obs_size=1, channels=2, hidden=2))
    with torch.no_grad():
        for p in icm.parameters():
            p.zero_()
        convs = [m for m in icm.phi if isinstance(m, torch.nn.Conv2d)]
        convs[0].weight[0, 0, 1, 1], convs[0].weight[1, 0, 1, 1] = 1.0, 2.0
        for conv in convs[1:]:
            conv.weight[0, 0, 1, 1] = conv.weight[1, 1, 1, 1] = 1.0
        f1, _, f2 = icm.forward_model  # input (phi_1, phi_2, one_hot(a)) -> 2 -> 2
        f1.weight[0, 0] = 1.0
        f1.weight[1, 1] = 1.0
        f1.weight[1, 2:] = torch.tensor([0.0, 1.0, 2.0])
        f2.weight.copy_(torch.eye(2))
        f2.bias[0] = 0.1
        g1, _, g2 = icm.inverse  # input (phi_t, phi_tp1) -> 2 -> 3
        g1.weight[0, 0], g1.weight[0, 2] = 1.0, -1.0
        g1.weight[1, 0], g1.weight[1, 2] = -1.0, 1.0
        g2.weight[0, 0] = g2.weight[1, 1] = 1.0
    return icm


def test_default_shapes_and_the_288_features():
    icm = ICM()
    assert icm.cfg.feature_dim == 288
    obs, nxt, actions = views(10, 20, 30), views(40, 50, 60), torch.tensor([0, 1, 2])
    assert icm.preprocess(obs).shape == (3, 1, 42, 42)
    phi = icm.features(obs)
    assert phi.shape == (3, 288)
    assert icm.inverse_logits(phi, phi).shape == (3, 3)
    assert icm.predict_next(phi, actions).shape == (3, 288)
    assert intrinsic_reward(icm, obs, nxt, actions, 0.01).shape == (3,)
    inv, fwd = icm_losses(icm, obs, nxt, actions)
    assert inv.shape == fwd.shape == ()


def test_colour_input_keeps_three_channels():
    icm = ICM(ICMConfig(grey=False))
    assert icm.preprocess(views(7)).shape == (1, 3, 42, 42)
    assert icm.features(views(7)).shape == (1, 288)


def test_preprocess_is_the_channel_mean_averaged_over_2x2_blocks():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (2, 84, 84, 3), dtype=np.uint8)
    expected = img.astype(np.float64).mean(-1).reshape(2, 42, 2, 42, 2).mean((2, 4)) / 255.0
    got = ICM().preprocess(torch.from_numpy(img))[:, 0].numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


def test_linear_layers_start_with_normalized_columns():
    icm = ICM()
    for layer in [*icm.inverse[::2], *icm.forward_model[::2]]:
        np.testing.assert_allclose(layer.weight.norm(dim=1).detach().numpy(), 0.01, rtol=1e-5)
        assert not layer.bias.any()


def test_intrinsic_reward_hand_computed():
    icm = tiny_icm()
    obs, nxt = views(51, 51), views(102, 153)  # m = 0.2 then 0.4 or 0.6
    actions = torch.tensor([0, 2])
    # phi_t = (0.2, 0.4); f = (0.2 + 0.1, 0.4 + a) = (0.3, 0.4) for a = 0, (0.3, 2.4) for a = 2
    # phi_tp1 = (0.4, 0.8) and (0.6, 1.2): squared errors summed over both features
    err = np.array([(0.3 - 0.4) ** 2 + (0.4 - 0.8) ** 2, (0.3 - 0.6) ** 2 + (2.4 - 1.2) ** 2])
    r = intrinsic_reward(icm, obs, nxt, actions, eta=0.01)
    np.testing.assert_allclose(r.numpy(), 0.01 / 2 * err, rtol=1e-5)
    np.testing.assert_allclose(intrinsic_reward(icm, obs, nxt, actions, eta=1.0).numpy(), err / 2, rtol=1e-5)


def test_forward_loss_hand_computed():
    icm = tiny_icm()
    _, fwd = icm_losses(icm, views(51, 51), views(102, 153), torch.tensor([0, 2]))
    err = np.array([0.01 + 0.16, 0.09 + 1.44])
    assert fwd.item() == pytest.approx((0.5 * err).mean(), rel=1e-5)  # mean over transitions, sum over features


def test_inverse_loss_is_the_cross_entropy_hand_computed():
    icm = tiny_icm()
    obs, nxt, actions = views(51, 153), views(102, 51), torch.tensor([1, 0])
    # d = phi_t,1 - phi_tp1,1 = -0.2, +0.4: logits (relu(d), relu(-d), 0) = (0, 0.2, 0), (0.4, 0, 0)
    logits = np.array([[0.0, 0.2, 0.0], [0.4, 0.0, 0.0]])
    logp = logits - np.log(np.exp(logits).sum(1, keepdims=True))
    inv, _ = icm_losses(icm, obs, nxt, actions)
    assert inv.item() == pytest.approx(-(logp[0, 1] + logp[1, 0]) / 2, rel=1e-5)


def test_icm_loss_weights_as_the_code():
    cfg = ICMConfig()
    loss = icm_loss(torch.tensor(1.0), torch.tensor(2.0), cfg)
    assert loss.item() == pytest.approx(10 * (0.8 * 1.0 + 0.2 * 2.0))


def _encoder_grad(icm: ICM, loss: torch.Tensor) -> float:
    icm.zero_grad()
    loss.backward()
    return sum(float(p.grad.abs().sum()) for p in icm.phi.parameters() if p.grad is not None)


@pytest.mark.parametrize("to_features", [True, False])
def test_which_losses_train_the_features(to_features):
    torch.manual_seed(0)
    icm = ICM(ICMConfig(forward_grad_to_features=to_features))
    obs, nxt, actions = views(10, 200, 90), views(60, 30, 250), torch.tensor([0, 1, 2])
    inv, _ = icm_losses(icm, obs, nxt, actions)
    assert _encoder_grad(icm, inv) > 0  # the inverse loss always shapes phi
    _, fwd = icm_losses(icm, obs, nxt, actions)
    assert (_encoder_grad(icm, fwd) > 0) == to_features  # the code's default: the forward loss does too
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in icm.forward_model.parameters())


def test_intrinsic_reward_carries_no_gradient():
    icm = ICM()
    r = intrinsic_reward(icm, views(10, 20), views(30, 40), torch.tensor([0, 1]), 0.01)
    assert not r.requires_grad
    assert all(p.grad is None for p in icm.parameters())


def test_combined_reward_adds_then_clips():
    r = combined_reward(torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.3, 0.3, 2.0]), clip=1.0)
    np.testing.assert_allclose(r.numpy(), [1.0, 0.3, 1.0])
    unclipped = combined_reward(torch.tensor([1.0]), torch.tensor([0.3]), clip=None)
    assert unclipped.item() == pytest.approx(1.3)


def test_config_is_frozen_and_replaceable():
    cfg = dataclasses.replace(ICMConfig(), eta=0.1)
    assert cfg.eta == 0.1 and ICMConfig().eta == 0.01
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.eta = 1.0


# ------------------------------------------------------------------ ICM in the A3C trainer (method "icm")

def test_rollout_losses_match_icm_losses_in_value_and_gradient():
    torch.manual_seed(0)
    icm = ICM()
    obs = torch.randint(0, 256, (6, 84, 84, 3), dtype=torch.uint8)
    table = icm.preprocess(obs)
    states, nxt = torch.tensor([0, 1, 2, 2, 5]), torch.tensor([1, 2, 2, 3, 0])  # views repeat, one blocked move
    actions = torch.tensor([0, 1, 0, 2, 1])
    inv_a, fwd_a, errors = rollout_losses(icm, table, states, nxt, actions)
    (inv_a + fwd_a).backward()
    grads_a = [p.grad.clone() for p in icm.parameters()]
    icm.zero_grad()
    inv_b, fwd_b = icm_losses(icm, obs[states], obs[nxt], actions)
    (inv_b + fwd_b).backward()
    torch.testing.assert_close(inv_a, inv_b)
    torch.testing.assert_close(fwd_a, fwd_b)
    torch.testing.assert_close(errors.detach() * 0.01, intrinsic_reward(icm, obs[states], obs[nxt], actions, 0.01))
    for ga, p in zip(grads_a, icm.parameters()):
        torch.testing.assert_close(ga, p.grad)


ICM_RUN = A3CConfig(scene="Bathroom", num_goals=2, method="icm", num_workers=1, envs_per_worker=4,
                    total_frames=400, checkpoint_every=200, seed=5, threads_per_worker=1)


def _learner(cfg):
    from mgvn.a3c import Learner, make_icm, make_icm_optimizer, make_optimizers
    from mgvn.envs import resolve_goals
    from mgvn.nets import MultigoalNet
    from mgvn.runs import observation_tensor
    from mgvn.scenes.graph import load_scene

    scene = load_scene(cfg.scene, 0)
    torch.manual_seed(cfg.seed)
    net = MultigoalNet()
    opt, _ = make_optimizers(cfg, list(net.parameters()), SharedRMSprop.make_state(list(net.parameters())), None)
    icm, square_avg = make_icm(cfg)
    icm_opt = make_icm_optimizer(cfg, list(icm.parameters()), square_avg)
    learner = Learner(cfg, 0, scene, observation_tensor(scene), resolve_goals(scene, None, 2, 0), net, opt,
                      shared_icm=icm, icm_optimizer=icm_opt)
    return learner, icm


def test_curiosity_adds_the_bonus_of_the_icm_before_its_step_and_then_steps_only_the_icm():
    learner, shared_icm = _learner(ICM_RUN)
    learner.sync_weights()
    rollout = learner.act()
    before = [p.detach().clone() for p in shared_icm.parameters()]
    policy_before = [p.detach().clone() for p in learner.shared_net.parameters()]
    # the bonus by hand, with the ICM as it was while acting
    icm = ICM(ICM_RUN.icm)
    icm.load_state_dict(shared_icm.state_dict())
    obs = learner.obs_table
    expected = intrinsic_reward(icm, obs[rollout.states.flatten()], obs[torch.from_numpy(rollout.reached).flatten()],
                                rollout.actions.flatten(), ICM_RUN.icm.eta).view(rollout.actions.shape)
    rewards, stats = learner.curiosity(rollout)
    torch.testing.assert_close(rewards, (rollout.rewards + expected).clamp(-1, 1))
    assert stats["intrinsic_reward"] == pytest.approx(float(expected.mean()), rel=1e-5)
    assert any(not torch.equal(a, b) for a, b in zip(before, shared_icm.parameters()))  # the shared ICM stepped
    assert all(torch.equal(a, b) for a, b in zip(policy_before, learner.shared_net.parameters()))  # not the policy


def test_a3c_trainer_with_icm_resumes_bit_identically_and_returns_the_icm(tmp_path):
    torch.set_num_threads(1)  # the threads the runs leave set: the same initialisation for each (train's docstring)
    full = train(ICM_RUN, progress=False)
    ckpt = tmp_path / "icm.pt"
    train(dataclasses.replace(ICM_RUN, total_frames=200), checkpoint=ckpt, progress=False)
    assert "icm_model" in load_checkpoint(ckpt)
    resumed = train(ICM_RUN, checkpoint=ckpt, progress=False)
    for a, b in zip(full.net.parameters(), resumed.net.parameters()):
        assert torch.equal(a, b)
    for a, b in zip(full.modules["icm"].parameters(), resumed.modules["icm"].parameters()):
        assert torch.equal(a, b)
    assert full.stats["icm_inverse_loss"] > 0 and "intrinsic_reward" in full.stats
    # the same run without the bonus: the ICM changes what the policy learns
    plain = train(dataclasses.replace(ICM_RUN, method="a3c"), progress=False)
    assert plain.modules == {}
    assert any(not torch.equal(a, b) for a, b in zip(full.net.parameters(), plain.net.parameters()))


def test_icm_settings_are_in_an_icm_run_identity_only():
    from mgvn.runner import identity_hash, run_identity

    a3c = A3CConfig(method="a3c")
    assert "icm" not in run_identity(a3c)
    assert run_identity(dataclasses.replace(a3c, icm=ICMConfig(eta=0.1))) == run_identity(a3c)
    icm_id = run_identity(A3CConfig(method="icm"))
    assert icm_id["icm"]["eta"] == 0.01
    assert identity_hash(run_identity(A3CConfig(method="icm", icm=ICMConfig(eta=0.1)))) != identity_hash(icm_id)
    # read back from JSON, the nested settings are a config again
    back = A3CConfig(**json.loads(json.dumps(dataclasses.asdict(A3CConfig(method="icm")))))
    assert back == A3CConfig(method="icm")


def test_fig7_lists_icm_once_per_cell_for_the_single_branch_model():
    from mgvn.experiments import fig7_grid

    cfgs = fig7_grid(frames={4: 1000}, seeds=(0,), scaling=(), methods=("icm",))
    assert [(c.method, c.multibranch, c.num_goals) for c in cfgs] == [("icm", False, 2), ("icm", False, 4)]
    with pytest.raises(ValueError, match="icm must be an ICMConfig"):
        A3CConfig(method="icm", icm=3).validate()
