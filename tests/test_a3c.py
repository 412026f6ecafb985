"""A3C: returns and losses against hand-computed values, InvDM labels, config checks, resume, learning."""

import dataclasses

import numpy as np
import pytest
import torch

from mgvn.a3c import A3CConfig, SharedRMSprop, a3c_losses, load_checkpoint, n_step_returns, train
from mgvn.invdm import invdm_batch, invdm_loss
from mgvn.nets import MultigoalNet
from mgvn.runs import threads_for


def test_n_step_returns_hand_computed():
    rewards = torch.tensor([[0.0], [0.0], [1.0], [0.0], [0.0]])
    dones = torch.tensor([[False], [False], [True], [False], [False]])
    R = n_step_returns(rewards, dones, torch.tensor([0.5]), gamma=0.9)
    # t=4: 0.9*0.5; t=3: 0.9*0.45; t=2: terminal, 1; t=1: 0.9; t=0: 0.81
    np.testing.assert_allclose(R[:, 0].numpy(), [0.81, 0.9, 1.0, 0.405, 0.45], rtol=1e-6)


def test_a3c_losses_hand_computed():
    logits = torch.tensor([[0.0, 0.0, 0.0], [np.log(2.0), 0.0, 0.0]])
    values = torch.tensor([0.5, 0.2])
    actions = torch.tensor([1, 0])
    returns = torch.tensor([1.0, 0.0])
    pl, vl, ent = a3c_losses(logits, values, actions, returns)
    # pi_1 = (1/3,1/3,1/3); pi_2 = (1/2,1/4,1/4)
    adv = np.array([0.5, -0.2])
    logp = np.array([np.log(1 / 3), np.log(1 / 2)])
    assert pl.item() == pytest.approx(-(logp * adv).sum(), rel=1e-6)
    assert vl.item() == pytest.approx((adv ** 2).sum(), rel=1e-6)
    h = np.log(3) + -(0.5 * np.log(0.5) + 2 * 0.25 * np.log(0.25))
    assert ent.item() == pytest.approx(h, rel=1e-6)


def test_policy_gradient_does_not_flow_into_the_advantage():
    logits = torch.zeros(1, 3, requires_grad=True)
    values = torch.tensor([0.3], requires_grad=True)
    pl, _, _ = a3c_losses(logits, values, torch.tensor([2]), torch.tensor([1.0]))
    pl.backward()
    assert values.grad is None or values.grad.abs().sum() == 0


def test_rmsprop_step_hand_computed():
    p = torch.tensor([1.0])
    v = torch.zeros(1)
    g = torch.tensor([2.0])
    SharedRMSprop([p], [v], lr=0.1, alpha=0.9, eps=0.01).step([g])
    # v = 0.1 * 4 = 0.4; step = 0.1 * 2 / (sqrt(0.4) + 0.01)
    assert v.item() == pytest.approx(0.4)
    assert p.item() == pytest.approx(1.0 - 0.2 / (np.sqrt(0.4) + 0.01), rel=1e-6)
    p2, v2 = torch.tensor([1.0]), torch.zeros(1)
    SharedRMSprop([p2], [v2], lr=0.1, alpha=0.9, eps=0.01, eps_inside_sqrt=True).step([g])
    assert p2.item() == pytest.approx(1.0 - 0.2 / np.sqrt(0.41), rel=1e-6)


def test_invdm_labels_and_validity_on_a_constructed_rollout():
    T, B = 4, 2
    feats = torch.arange(T * B, dtype=torch.float32).reshape(T, B, 1)
    actions = torch.tensor([[0, 1], [2, 0], [1, 1], [0, 2]])
    dones = torch.tensor([[False, False], [False, True], [False, False], [False, False]])
    prev = torch.tensor([[-1.0], [-2.0]])
    before, after, labels, valid = invdm_batch(feats, actions, dones, prev, torch.tensor([2, 1]),
                                               torch.tensor([False, True]))
    # pair t = (x_{t-1}, x_t) labelled a_{t-1}
    assert before[0, :, 0].tolist() == [-1.0, -2.0] and after[0, :, 0].tolist() == [0.0, 1.0]
    assert before[2, 1, 0].item() == feats[1, 1, 0].item()
    assert labels[:, 0].tolist() == [2, 0, 2, 1]
    assert labels[:, 1].tolist() == [1, 1, 0, 1]
    # env 1: previous rollout ended an episode; its step 1 ended one too -> pair 2 invalid
    assert valid[:, 0].tolist() == [True, True, True, True]
    assert valid[:, 1].tolist() == [False, True, False, True]
    _, _, _, v0 = invdm_batch(feats, actions, dones, None, torch.tensor([0, 0]), torch.tensor([False, False]))
    assert not v0[0].any()


def test_invdm_loss_is_cross_entropy_over_valid_pairs():
    logits = torch.tensor([[[2.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    labels = torch.tensor([[0, 2]])
    valid = torch.tensor([[True, False]])
    loss, acc, n = invdm_loss(logits, labels, valid)
    assert n == 1 and acc == 1.0
    assert loss.item() == pytest.approx(-np.log(np.exp(2) / (np.exp(2) + 2)), rel=1e-6)


def test_network_sizes_follow_the_paper():
    net = MultigoalNet()
    assert net.encoder.conv1.out_channels == 16 and net.encoder.conv1.kernel_size == (8, 8)
    assert net.encoder.conv1.stride == (4, 4)
    assert net.encoder.conv2.out_channels == 32 and net.encoder.conv2.stride == (2, 2)
    assert net.encoder.fc.out_features == 256 and net.fc_a.out_features == 256
    assert net.action_predictor[0].out_features == 64 and net.lstm.hidden_size == 256
    obs = torch.zeros(2, 84, 84, 3, dtype=torch.uint8)
    logits, value, (h, c) = net(obs, obs, net.initial_state(2))
    assert logits.shape == (2, 3) and value.shape == (2,) and h.shape == (2, 256)


@pytest.mark.parametrize("change, message", [
    (dict(lr=0.0), "lr must be positive"),
    (dict(lr=-1e-3), "lr must be positive"),
    (dict(t_max=0), "t_max must be a positive integer"),
    (dict(method="ppo"), "unknown method 'ppo'"),
    (dict(scene="Garage"), "unknown scene 'Garage'"),
])
def test_bad_configs_are_refused_with_a_clear_message(change, message):
    with pytest.raises(ValueError, match=message):
        train(dataclasses.replace(A3CConfig(total_frames=40), **change), progress=False)


def test_more_goals_than_candidates_is_refused():
    with pytest.raises(ValueError, match="goal candidates"):
        train(A3CConfig(num_goals=10_000, total_frames=40), progress=False)


TINY = A3CConfig(scene="Bathroom", num_goals=2, method="invdm+mgcl", num_workers=1, envs_per_worker=4,
                 total_frames=400, checkpoint_every=200, seed=3)


def _threads_as_the_runs_leave_them():
    """A synchronous run is bit-reproducible when started with the same torch threads (``train``'s docstring):
    those its learner sets, whatever an earlier test left."""
    torch.set_num_threads(threads_for(1, TINY.threads_per_worker))


def test_synchronous_mode_is_bit_reproducible():
    _threads_as_the_runs_leave_them()
    a = train(TINY, progress=False)
    b = train(TINY, progress=False)
    for pa, pb in zip(a.net.parameters(), b.net.parameters()):
        assert torch.equal(pa, pb)
    assert a.curve.tolist() == b.curve.tolist()


def test_a_killed_run_resumes_from_its_checkpoint_and_matches_an_unbroken_run(tmp_path):
    _threads_as_the_runs_leave_them()
    full = train(TINY, progress=False)
    ckpt = tmp_path / "run.pt"
    half = train(dataclasses.replace(TINY, total_frames=200), checkpoint=ckpt, progress=False)
    assert half.frames == 200 and load_checkpoint(ckpt)["frames"] == 200  # loads with weights_only=True
    resumed = train(TINY, checkpoint=ckpt, progress=False)
    assert resumed.frames == 400
    for pa, pb in zip(full.net.parameters(), resumed.net.parameters()):
        assert torch.equal(pa, pb)


def test_checkpoint_of_another_configuration_is_refused(tmp_path):
    ckpt = tmp_path / "run.pt"
    train(dataclasses.replace(TINY, total_frames=200), checkpoint=ckpt, progress=False)
    with pytest.raises(ValueError, match="different configuration"):
        train(dataclasses.replace(TINY, lr=1e-3), checkpoint=ckpt, progress=False)


def test_mgcl_relabels_and_invdm_learns_in_a_short_run():
    r = train(dataclasses.replace(TINY, total_frames=2000), progress=False)
    assert r.stats["relabelled"] > 0
    assert r.stats["invdm_acc"] > 0.34  # above chance for three actions


def test_async_workers_train_one_shared_model():
    r = train(dataclasses.replace(TINY, num_workers=2, total_frames=800), progress=False)
    assert r.frames >= 800
    assert sum(r.curve) == r.stats["episodes"]


def _children(pid: int) -> list[int]:
    import os

    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return out


def test_a_worker_that_dies_stops_the_run_with_an_error_instead_of_hanging():
    import os
    import signal
    import threading
    import time

    def kill_a_worker():
        for _ in range(600):
            time.sleep(0.1)
            kids = [p for p in _children(os.getpid())
                    if "spawn" in open(f"/proc/{p}/cmdline").read().replace("\0", " ")]
            if len(kids) >= 2:
                time.sleep(1.0)
                os.kill(kids[0], signal.SIGKILL)
                return

    threading.Thread(target=kill_a_worker, daemon=True).start()
    t0 = time.time()
    with pytest.raises(RuntimeError, match="died with exit code -9"):
        train(dataclasses.replace(TINY, num_workers=2, total_frames=10 ** 7), progress=False)
    assert time.time() - t0 < 300


def test_workers_stop_when_the_training_process_is_killed(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "train.py"
    script.write_text(
        "import dataclasses\n"
        "from mgvn.a3c import A3CConfig, train\n"
        "if __name__ == '__main__':\n"
        f"    cfg = A3CConfig(**{dataclasses.asdict(dataclasses.replace(TINY, num_workers=2, total_frames=10 ** 8))!r})\n"
        "    train(cfg, progress=False)\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(__import__('pathlib').Path(__file__).parents[1])] + sys.path))
    proc = subprocess.Popen([sys.executable, str(script)], env=env)
    try:
        workers = []
        for _ in range(1200):
            time.sleep(0.1)
            workers = [p for p in _children(proc.pid)
                       if "spawn_main" in open(f"/proc/{p}/cmdline").read()]
            if len(workers) >= 2:
                break
        assert len(workers) >= 2, "the workers did not start"
        time.sleep(2.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 60
        alive = workers
        while alive and time.time() < deadline:
            time.sleep(0.2)
            alive = [p for p in alive if os.path.exists(f"/proc/{p}") and
                     open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"]
        assert not alive, f"workers {alive} outlived the killed trainer"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_gradient_clipping_is_per_part_so_invdm_cannot_shrink_the_policy_gradient():
    from mgvn.a3c import clip_grad_norm_by_part

    net = MultigoalNet()
    for p in net.parameters():
        p.grad = torch.zeros_like(p)
    net.action_predictor[0].weight.grad.fill_(1.0)  # a huge InvDM-head gradient
    net.policy.weight.grad[0, 0] = 0.3  # a small policy gradient, under the clip
    net.encoder.fc.bias.grad[:4] = 2.0  # shared part: norm 4
    n_head = float(net.action_predictor[0].weight.grad.norm())
    total = clip_grad_norm_by_part(net, 0.5)
    assert total == pytest.approx((n_head ** 2 + 0.3 ** 2 + 4.0 ** 2) ** 0.5, rel=1e-5)
    assert float(net.policy.weight.grad[0, 0]) == pytest.approx(0.3)  # untouched
    assert float(net.action_predictor[0].weight.grad.norm()) == pytest.approx(0.5, rel=1e-5)
    assert float(net.encoder.fc.bias.grad.norm()) == pytest.approx(0.5, rel=1e-5)
    groups = net.clip_groups()
    assert sum(p.numel() for g in groups.values() for p in g) == sum(p.numel() for p in net.parameters())


def test_initialisation_is_orthogonal_with_a_near_uniform_first_policy():
    torch.manual_seed(0)
    net = MultigoalNet()
    w = net.encoder.fc.weight  # (256, 2592): orthogonal rows, scaled by sqrt(2)
    np.testing.assert_allclose((w @ w.T).detach().numpy(), 2.0 * np.eye(256), atol=1e-4)
    assert float(net.encoder.fc.bias.detach().abs().max()) == 0.0 and float(net.policy.bias.detach().abs().max()) == 0.0
    assert float(net.policy.weight.detach().norm(dim=1).max()) == pytest.approx(0.01, rel=1e-4)
    obs = torch.randint(0, 256, (8, 84, 84, 3), dtype=torch.uint8)
    with torch.no_grad():
        logits, value, _ = net(obs, obs.flip(0), net.initial_state(8))
    p = torch.softmax(logits, -1)
    assert float((p - 1 / 3).abs().max()) < 0.05


def test_init_choice_is_checked_and_pytorch_init_keeps_layer_defaults():
    with pytest.raises(ValueError, match="init"):
        A3CConfig(init="xavier").validate()
    with pytest.raises(ValueError, match="init"):
        MultigoalNet(init="xavier")
    torch.manual_seed(0)
    assert float(MultigoalNet(init="pytorch").encoder.fc.bias.detach().abs().max()) > 0  # default: uniform biases


def test_a_checkpoint_from_before_a_new_config_field_resumes_only_with_the_old_behaviour(tmp_path):
    import json as _json

    ckpt = tmp_path / "run.pt"
    cfg = dataclasses.replace(TINY, total_frames=200, init="pytorch", clip_per_part=False)
    train(cfg, checkpoint=ckpt, progress=False)
    d = torch.load(ckpt, weights_only=True)
    saved = _json.loads(d["config"])
    del saved["init"], saved["clip_per_part"]  # as written by an older mgvn
    d["config"] = _json.dumps(saved)
    torch.save(d, ckpt)
    with pytest.raises(ValueError, match="clip_per_part.*init|init.*clip_per_part"):
        train(dataclasses.replace(TINY, total_frames=400), checkpoint=ckpt, progress=False)  # today's defaults differ
    old = dataclasses.replace(cfg, total_frames=400, init="pytorch", clip_per_part=False)
    r = train(old, checkpoint=ckpt, progress=False)  # what the older mgvn did: resumes
    assert r.frames >= 400
