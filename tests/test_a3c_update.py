"""The trainer's batched update against the paper's algorithm written step by step.

``Learner`` acts without gradients, then runs the network once over the whole
rollout with gradients (:meth:`mgvn.a3c.Learner.forward`), relabels MgCl's
samples as index arrays, and keeps its parameters, gradients and RMSProp
statistics in flat tensors. None of that may change what is computed: the
gradient of one update must equal the one obtained by encoding every view with
gradients as it is visited, one MgCl rollout at a time, as Algorithm 1 reads.
"""

import numpy as np
import pytest
import torch

from mgvn.a3c import (A3CConfig, Learner, SharedRMSprop, a3c_losses, make_optimizers, n_step_returns,
                      observation_tensor)
from mgvn.flatparams import as_flat, flatten_gradients_, flatten_parameters_, views_like
from mgvn.invdm import invdm_batch, invdm_loss
from mgvn.mgcl import relabel_for_goals
from mgvn.nets import MultigoalNet


class Capture:
    """An "optimizer" that records the gradients it is given and changes nothing."""

    def __init__(self):
        self.grads = []

    def step(self, grads):
        self.grads.append([g.clone() for g in grads])


def _reference_gradient(learner: Learner, rollout, prev) -> list[torch.Tensor]:
    """Algorithm 1 step by step: every view encoded with gradients when visited (uint8 input path)."""
    cfg, net, obs = learner.cfg, learner.net, learner.obs_table
    f_goals = net.encoder(obs[torch.as_tensor(learner.goals)])
    h, c = rollout.lstm_start
    feats, hs, logits, values = [], [], [], []
    for t in range(cfg.t_max):
        f_s = net.encoder(obs[rollout.states[t]])
        h, c = net.recur(f_s, (h, c), rollout.episode_starts[t])
        lg, v = net.heads(net.h_a(f_s, f_goals[rollout.goal_slots[t]]), h)
        feats.append(f_s), hs.append(h), logits.append(lg), values.append(v)
    returns = n_step_returns(rollout.rewards, rollout.dones, rollout.bootstrap_value, cfg.gamma)
    pl, vl, en = a3c_losses(torch.stack(logits), torch.stack(values), rollout.actions, returns)
    F_s, H_s = torch.stack(feats), torch.stack(hs)
    acting_goals = learner.goals[rollout.goal_slots.numpy()]
    slot = {int(g): k for k, g in enumerate(learner.goals)}
    n_relabelled = 0
    for b in range(cfg.envs_per_worker):
        for rl in relabel_for_goals(rollout.reached[:, b], acting_goals[:, b], rollout.dones[:, b].numpy(),
                                    learner.goals, cfg.gamma):
            idx = torch.from_numpy(rl.steps)
            lg, v = net.heads(net.h_a(F_s[idx, b], f_goals[slot[rl.goal]].expand(len(idx), -1)), H_s[idx, b])
            p2, v2, e2 = a3c_losses(lg, v, rollout.actions[idx, b], torch.from_numpy(rl.returns))
            pl, vl, en = pl + p2, vl + v2, en + e2
            n_relabelled += len(idx)
    loss = (pl + cfg.value_coef * vl - cfg.ent_coef * en) / rollout.actions.numel()
    before, after, labels, valid = invdm_batch(F_s, rollout.actions, rollout.dones, *prev)
    il, _, _ = invdm_loss(net.invdm_logits(before, after), labels, valid)
    loss = loss + cfg.invdm_coef * il
    params = list(net.parameters())
    grads = torch.autograd.grad(loss, params, allow_unused=True)  # leaves the learner's .grad alone
    return [g if g is not None else torch.zeros_like(p) for g, p in zip(grads, params)], n_relabelled


def test_one_update_equals_the_step_by_step_algorithm(bathroom):
    goals = bathroom.choose_goals(4)
    # a huge clip leaves the gradient unclipped, so both sides compare the raw gradient
    cfg = A3CConfig(num_goals=4, method="invdm+mgcl", num_workers=1, envs_per_worker=6, max_grad_norm=1e9, seed=1,
                    invdm_update="joint")  # the summed loss, as Algorithm 1 reads
    torch.manual_seed(0)
    shared = MultigoalNet()
    capture = Capture()
    learner = Learner(cfg, 0, bathroom, observation_tensor(bathroom), goals, shared, capture)
    rollouts, seen_relabelled = [], 0
    act = learner.act
    learner.act = lambda: rollouts.append(act()) or rollouts[-1]
    for k in range(12):  # several rollouts: episodes end inside them, the InvDM pair 0 comes from the last one
        prev = (learner.prev_f, learner.prev_action.clone(), learner.prev_done.clone())
        stats = learner.rollout_and_update()
        reference, n_relabelled = _reference_gradient(learner, rollouts[-1], prev)
        assert stats["relabelled"] == n_relabelled
        seen_relabelled += n_relabelled
        for name, g_batched, g_ref in zip(dict(shared.named_parameters()), capture.grads[-1], reference):
            # equal up to float rounding (sums taken in another order): a wrong index or a missing term is O(1)
            err = float((g_batched - g_ref).norm() / g_ref.norm().clamp_min(1e-12))
            assert err < 1e-4, f"rollout {k}, {name}: relative error {err:.2e}"
        # walk the goals: move the shared weights so the next rollout differs
        with torch.no_grad():
            for p in shared.parameters():
                p.add_(torch.randn_like(p) * 1e-3)
    assert seen_relabelled > 0, "the rollouts must exercise MgCl"


def test_flat_rmsprop_equals_the_step_per_tensor_bit_for_bit():
    torch.manual_seed(0)
    shapes = [(4, 3), (7,), (2, 5, 3)]
    params = [torch.randn(s) for s in shapes]
    grads = [torch.randn(s) for s in shapes]
    for inside in (False, True):
        flat_p = torch.cat([p.flatten() for p in params])
        views_p = views_like(flat_p, params)
        per_tensor = [p.clone() for p in params]
        sq_flat, sq_per = SharedRMSprop.make_state(views_p), [torch.zeros(s) for s in shapes]
        flat_g = torch.cat([g.flatten() for g in grads])
        a = SharedRMSprop(views_p, sq_flat, 1e-2, 0.9, 1e-5, inside)
        b = SharedRMSprop(per_tensor, sq_per, 1e-2, 0.9, 1e-5, inside)
        assert a._flat[0] is not None and b._flat[0] is None  # one takes the flat path, the other not
        for _ in range(3):
            a.step(views_like(flat_g, params))
            b.step(grads)
        for x, y in zip(views_p, per_tensor):
            assert torch.equal(x, y)


def test_flat_parameters_keep_values_and_gradients_stay_views_after_backward():
    torch.manual_seed(0)
    net = MultigoalNet()
    before = [p.detach().clone() for p in net.parameters()]
    flat = flatten_parameters_(net)
    grad = flatten_gradients_(net)
    for p, q in zip(net.parameters(), before):
        assert torch.equal(p, q)
    assert as_flat(list(net.parameters())).data_ptr() == flat.data_ptr()
    obs = torch.randint(0, 255, (2, 84, 84, 3), dtype=torch.uint8)
    logits, value, _ = net(obs, obs, net.initial_state(2))
    (logits.sum() + value.sum()).backward()
    assert as_flat([p.grad for p in net.parameters()]).data_ptr() == grad.data_ptr()
    assert grad.abs().sum() > 0
    with pytest.raises(ValueError, match="1-D"):
        flatten_parameters_(MultigoalNet(), storage=torch.zeros(3))


def test_sampling_all_rows_at_once_draws_what_generator_choice_draws():
    from mgvn.a3c import sample_rows

    rng = np.random.default_rng(0)
    for _ in range(50):
        p = rng.random((40, 3)) ** 3  # unnormalised, some rows nearly one-hot
        seed = int(rng.integers(1 << 30))
        ours = sample_rows(p, np.random.default_rng(seed))
        one_by_one = np.random.default_rng(seed)
        assert ours.tolist() == [int(one_by_one.choice(3, p=row / row.sum())) for row in p]


def test_a_run_resumes_with_another_thread_setting(tmp_path):
    import dataclasses
    import os

    from mgvn.a3c import train

    # the setting differs (all cores by name, then 0 = cores / workers), the thread count does not:
    # torch's first run after a change of thread count rounds differently, which would leak into later tests
    cfg = A3CConfig(num_goals=2, num_workers=1, envs_per_worker=4, total_frames=400, checkpoint_every=200)
    ckpt = tmp_path / "run.pt"
    train(dataclasses.replace(cfg, total_frames=200, threads_per_worker=os.cpu_count()), checkpoint=ckpt, progress=False)
    resumed = train(cfg, checkpoint=ckpt, progress=False)
    assert resumed.frames == 400


def test_the_python_api_refuses_a_size_the_machine_cannot_hold_before_any_work():
    from mgvn.a3c import train

    with pytest.raises(ValueError, match="memory"):
        train(A3CConfig(num_workers=1, envs_per_worker=10**9, total_frames=40), progress=False)


def _learner(cfg, scene, goals, optimizer, invdm_optimizer=None, net_seed=0):
    torch.manual_seed(net_seed)
    shared = MultigoalNet()
    flatten_parameters_(shared)
    return Learner(cfg, 0, scene, observation_tensor(scene), goals, shared, optimizer, invdm_optimizer=invdm_optimizer)


def test_separate_update_gives_a3c_the_gradient_it_has_without_invdm(bathroom):
    """With ``invdm_update="separate"`` A3C's clipped gradient is the one the same learner gets without InvDM,
    and the InvDM's reaches only the encoder, ``h_a`` and its own head."""
    goals = bathroom.choose_goals(4)
    base = dict(num_goals=4, num_workers=1, envs_per_worker=6, seed=1)
    a3c_only, a3c_part, invdm_part = Capture(), Capture(), Capture()
    without = _learner(A3CConfig(method="mgcl", **base), bathroom, goals, a3c_only)
    with_invdm = _learner(A3CConfig(method="invdm+mgcl", invdm_update="separate", **base), bathroom, goals, a3c_part,
                          invdm_part)
    names = list(dict(without.shared_net.named_parameters()))
    invdm_reaches = {n.split(".")[0] for n in names} - {"lstm", "policy", "value"}
    for k in range(6):  # Capture changes no weight, so both learners act the same rollouts
        s0, s1 = without.rollout_and_update(), with_invdm.rollout_and_update()
        assert s0["grad_norm"] == pytest.approx(s1["grad_norm"], rel=1e-5)
        assert s1["invdm_grad_norm"] > 0
        for name, g0, g1, gi in zip(names, a3c_only.grads[-1], a3c_part.grads[-1], invdm_part.grads[-1]):
            torch.testing.assert_close(g1, g0, rtol=1e-5, atol=1e-8, msg=f"update {k}, {name}")
            if name.split(".")[0] not in invdm_reaches:
                assert float(gi.abs().max()) == 0.0, f"the InvDM's gradient reached {name}"
        assert all(float(g.norm()) <= 0.5 + 1e-5 for g in invdm_part.grads[-1])  # clipped on its own


def test_separate_update_with_zero_invdm_weight_trains_exactly_like_no_invdm(bathroom):
    """Real shared RMSProp: an InvDM whose step is weighted 0 leaves A3C's training unchanged, update after update
    (under ``joint`` the same InvDM would take over the clip and the statistics)."""
    goals = bathroom.choose_goals(2)
    base = dict(num_goals=2, num_workers=1, envs_per_worker=4, seed=2)
    learners = []
    for cfg in (A3CConfig(method="a3c", **base), A3CConfig(method="invdm", invdm_coef=0.0, **base)):
        torch.manual_seed(0)
        shared = MultigoalNet()
        flatten_parameters_(shared)
        params = list(shared.parameters())
        opt, invdm_opt = make_optimizers(cfg, params, SharedRMSprop.make_state(params),
                                         SharedRMSprop.make_state(params) if cfg.use_invdm else None)
        learners.append(Learner(cfg, 0, bathroom, observation_tensor(bathroom), goals, shared, opt,
                                invdm_optimizer=invdm_opt))
    for _ in range(8):
        for learner in learners:
            learner.rollout_and_update()
    a, b = (torch.cat([p.detach().flatten() for p in lr.shared_net.parameters()]) for lr in learners)
    assert float((a - b).abs().max()) < 1e-6
    assert float(learners[1].invdm_optimizer.square_avg[0].abs().max()) > 0  # the InvDM did compute its gradient


def test_the_invdm_step_is_its_weight_times_the_learning_rate_times_a_normalised_gradient():
    cfg = A3CConfig(method="invdm", invdm_coef=3.0, lr=1e-3, rmsprop_alpha=0.99, rmsprop_eps=1e-5)
    p = torch.zeros(4)
    _, invdm_opt = make_optimizers(cfg, [p], [torch.zeros(4)], [torch.zeros(4)])
    g = torch.tensor([2.0, -0.5, 1e-3, 0.0])
    invdm_opt.step([g])
    v = 0.01 * g ** 2  # (1 - alpha) g^2 from zero statistics
    torch.testing.assert_close(p, -3.0 * 1e-3 * g / (v.sqrt() + 1e-5))
    assert make_optimizers(A3CConfig(method="invdm"), [p], [torch.zeros(4)], None)[1] is None
