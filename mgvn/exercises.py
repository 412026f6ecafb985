"""Checkers for the chapters' code exercises: the reader's function against the reference.

Each ``check_*`` runs the reader's function and mgvn's on the same inputs
(hand-made edge cases first, then random ones) and raises ``AssertionError``
with the first input where they disagree; it returns a short message when all
agree.
"""

from __future__ import annotations

import numpy as np
import torch

from .a3c import a3c_losses, n_step_returns
from .evaluation import spl
from .experiments import frames_to_reach
from .invdm import invdm_batch
from .mgcl import relabel_for_goals
from .nets import BranchedLinear, MultigoalNet


def _returns_cases(rng):
    yield np.array([[0.0], [0.0], [1.0], [0.0], [0.0]]), np.array([[0], [0], [1], [0], [0]], bool), np.array([0.5]), 0.9
    yield np.zeros((5, 2)), np.zeros((5, 2), bool), np.array([1.0, -1.0]), 0.99
    for _ in range(20):
        T, B = int(rng.integers(1, 8)), int(rng.integers(1, 5))
        yield ((rng.random((T, B)) < 0.2).astype(float), rng.random((T, B)) < 0.2, rng.normal(size=B),
               float(rng.uniform(0.5, 1.0)))


def check_n_step_returns(fn) -> str:
    """``fn(rewards (T, B), dones (T, B) bool, bootstrap (B,), gamma) -> returns (T, B)`` (Eq. 1)."""
    rng = np.random.default_rng(0)
    for k, (r, d, v, g) in enumerate(_returns_cases(rng)):
        want = n_step_returns(torch.tensor(r), torch.tensor(d), torch.tensor(v), g).numpy()
        got = np.asarray(fn(r.copy(), d.copy(), v.copy(), g), dtype=float)
        assert got.shape == want.shape, f"case {k}: shape {got.shape}, expected {want.shape}"
        assert np.allclose(got, want, atol=1e-6), (
            f"case {k}: rewards={r.tolist()}, dones={d.astype(int).tolist()}, bootstrap={v.tolist()}, gamma={g}\n"
            f"got {np.round(got, 4).tolist()}\nexpected {np.round(want, 4).tolist()}")
    return "n-step returns: all 22 cases agree with mgvn.a3c.n_step_returns"


_LOSS_NAMES = ("policy_loss", "value_loss", "entropy")


def _losses_and_grads(fn, logits, values, actions, returns):
    """``fn``'s three losses and, for each, its gradient w.r.t. ``(logits (N, 3), values (N,))``.

    A loss that carries no gradient (a float, a detached tensor) gets ``None``.
    """
    lg, v = logits.clone().requires_grad_(True), values.clone().requires_grad_(True)
    out = tuple(fn(lg, v, actions.clone(), returns.clone()))
    assert len(out) == 3, f"expected (policy_loss, value_loss, entropy), got {len(out)} values"
    res = []
    for x in out:
        x = x if isinstance(x, torch.Tensor) else torch.tensor(float(x))
        assert x.numel() == 1, f"each loss must be a scalar, got shape {tuple(x.shape)}"
        grads = None
        if x.requires_grad:
            grads = [torch.zeros_like(t) if g is None else g
                     for g, t in zip(torch.autograd.grad(x, (lg, v), retain_graph=True, allow_unused=True), (lg, v))]
        res.append((float(x.detach()), grads))
    return res


def check_a3c_losses(fn) -> str:
    """``fn(logits (N, 3), values (N,), actions (N,), returns (N,)) -> (policy_loss, value_loss, entropy)``.

    Compares the three values and their gradients (``torch.autograd.grad``) w.r.t.
    the logits and the values with :func:`mgvn.a3c.a3c_losses`: the policy loss
    must not move the value (a detached advantage), the value loss must.
    """
    rng = np.random.default_rng(1)
    for k in range(20):
        n = int(rng.integers(1, 10))
        args = (torch.tensor(rng.normal(size=(n, 3))), torch.tensor(rng.normal(size=n)),
                torch.tensor(rng.integers(0, 3, n)), torch.tensor(rng.normal(size=n)))
        want = _losses_and_grads(a3c_losses, *args)
        got = _losses_and_grads(fn, *args)
        for name, (w, wg), (g, gg) in zip(_LOSS_NAMES, want, got):
            assert abs(w - g) < 1e-5 * max(1.0, abs(w)), f"case {k}: {name} = {g:.6f}, expected {w:.6f}"
            assert gg is not None, (f"case {k}: {name} carries no gradient; return a tensor computed from "
                                    "logits and values, not a float or a detached tensor")
            for wrt, a, b in zip(("logits", "values"), gg, wg):
                assert a.shape == b.shape and torch.allclose(a, b, atol=1e-6), (
                    f"case {k}: d {name} / d {wrt} = {np.round(a.detach().numpy(), 4).tolist()}, "
                    f"expected {np.round(b.numpy(), 4).tolist()}")
    return "A3C losses: all 20 cases agree with mgvn.a3c.a3c_losses, values and gradients"


def _relabel_cases(rng):
    yield [5, 7, 9, 3, 4], [1] * 5, [False] * 5, [1, 9]
    yield [9, 2, 9, 4, 5], [1] * 5, [False] * 5, [1, 9]
    yield [2, 3, 4, 5, 9], [1] * 5, [False] * 5, [1, 9]
    yield [2, 1, 6, 9, 3], [1, 1, 4, 4, 4], [False, True, False, False, False], [1, 4, 9]
    # an episode cut by the step cap (done without reaching goal 1): 9 is reached in the next episode
    yield [5, 3, 9], [1, 1, 7], [False, True, False], [1, 7, 9]
    yield [5, 3, 9], [1, 1, 7], [False, True, False], [1, 3, 7, 9]
    yield [9, 4, 9, 9], [4, 4, 4, 4], [False, True, True, False], [4, 9]
    for _ in range(40):
        T = int(rng.integers(1, 12))
        goal_set = sorted(rng.choice(8, size=int(rng.integers(2, 5)), replace=False).tolist())
        goals, dones, g = [], [], int(rng.choice(goal_set))
        nxt = rng.integers(0, 8, T).tolist()
        for t in range(T):
            goals.append(g)
            dones.append(nxt[t] == g or bool(rng.random() < 0.15))  # reached, or cut by the step cap
            if dones[-1]:
                g = int(rng.choice(goal_set))
        yield nxt, goals, dones, goal_set


def check_relabel(fn) -> str:
    """``fn(next_states, goals, dones, goal_set, gamma) -> list of (goal, steps, rewards, returns)``.

    Compared with :func:`mgvn.mgcl.relabel_for_goals` in order; each item may be
    a tuple or an object with those attributes. Some episodes end without reaching
    their goal (the step cap), so ``dones`` is not implied by the states.
    """
    rng = np.random.default_rng(2)
    cases = list(_relabel_cases(rng))

    def norm(x):
        if isinstance(x, tuple):
            g, s, r, R = x
        else:
            g, s, r, R = x.goal, x.steps, x.rewards, x.returns
        return int(g), np.asarray(s).tolist(), np.asarray(r, float), np.asarray(R, float)

    for k, (nxt, goals, dones, gs) in enumerate(cases):
        want = [norm(x) for x in relabel_for_goals(nxt, goals, dones, gs, 0.9)]
        got = [norm(x) for x in fn(list(nxt), list(goals), list(dones), list(gs), 0.9)]
        where = f"case {k}: next_states={list(nxt)}, goals={list(goals)}, dones={list(dones)}, goal_set={gs}"
        assert len(got) == len(want), f"{where}\ngot {len(got)} extra rollouts, expected {len(want)}: " \
                                      f"{[(w[0], w[1]) for w in want]}"
        for a, b in zip(got, want):
            assert a[0] == b[0] and a[1] == b[1], f"{where}\ngot goal {a[0]} steps {a[1]}, expected goal {b[0]} steps {b[1]}"
            assert np.allclose(a[2], b[2]) and np.allclose(a[3], b[3], atol=1e-6), f"{where}\nrewards/returns differ for goal {b[0]}"
    return f"MgCl relabelling: all {len(cases)} cases agree with mgvn.mgcl.relabel_for_goals"


def check_spl(fn) -> str:
    """``fn(successes, shortest, taken) -> float`` (Anderson et al. 2018).

    Some cases have ``taken < shortest`` (and ``0 / 0``), where ``max(p, l)`` keeps
    each term in ``[0, 1]``.
    """
    rng = np.random.default_rng(3)
    cases = [([1, 0, 1], [4, 5, 6], [4, 9, 12]), ([0, 0], [3, 3], [3, 3]), ([1], [0], [0]),
             ([1, 1], [6, 4], [3, 4]), ([1, 0, 1], [8, 2, 5], [2, 1, 10])]
    for _ in range(20):
        n = int(rng.integers(1, 10))
        l = rng.integers(1, 20, n)
        cases.append((rng.random(n) < 0.6, l, np.maximum(l + rng.integers(-4, 30, n), 0)))
    for k, (s, l, p) in enumerate(cases):
        want, got = spl(s, l, p), float(fn(np.asarray(s), np.asarray(l), np.asarray(p)))
        assert abs(want - got) < 1e-9, (f"case {k}: successes={np.asarray(s).astype(int).tolist()}, "
                                        f"shortest={np.asarray(l).tolist()}, taken={np.asarray(p).tolist()}\n"
                                        f"got {got:.6f}, expected {want:.6f}")
    return f"SPL: all {len(cases)} cases agree with mgvn.evaluation.spl"


def _invdm_cases(rng):
    # one episode of 4 steps ending at step 2, first rollout of the run
    yield np.array([[0], [2], [1], [0]]), np.array([[0], [0], [1], [0]], bool), np.array([1]), np.array([False]), True
    # a later rollout: pair 0 takes the last action of the previous rollout; there an episode ended
    yield np.array([[1, 2], [0, 0], [2, 1]]), np.zeros((3, 2), bool), np.array([2, 0]), np.array([True, False]), False
    for _ in range(30):
        T, B = int(rng.integers(1, 7)), int(rng.integers(1, 5))
        yield (rng.integers(0, 3, (T, B)), rng.random((T, B)) < 0.25, rng.integers(0, 3, B), rng.random(B) < 0.25,
               bool(rng.random() < 0.3))


def check_invdm_pairs(fn) -> str:
    """``fn(actions (T, B), dones (T, B) bool, prev_action (B,), prev_done (B,) bool, first: bool) -> (labels, valid)``.

    The labels ``(T, B)`` and validity ``(T, B) bool`` of the InvDM pairs
    ``(x_{t-1}, x_t)`` of one rollout, compared with :func:`mgvn.invdm.invdm_batch`;
    ``first`` is True in the first rollout of a run (no previous view).
    """
    rng = np.random.default_rng(4)
    for k, (a, d, pa, pd, first) in enumerate(_invdm_cases(rng)):
        T, B = a.shape
        feats = torch.randn(T, B, 4)
        prev_feat = None if first else torch.randn(B, 4)
        _, _, labels, valid = invdm_batch(feats, torch.tensor(a), torch.tensor(d), prev_feat, torch.tensor(pa),
                                          torch.tensor(pd))
        want_l, want_v = labels.numpy(), valid.numpy()
        got = fn(a.copy(), d.copy(), pa.copy(), pd.copy(), first)
        got_l, got_v = (np.asarray(x) for x in got)
        where = (f"case {k}: actions={a.tolist()}, dones={d.astype(int).tolist()}, prev_action={pa.tolist()}, "
                 f"prev_done={pd.astype(int).tolist()}, first={first}")
        assert got_v.shape == want_v.shape and got_l.shape == want_l.shape, (
            f"{where}\nshapes labels {got_l.shape}, valid {got_v.shape}; expected {want_l.shape} for both")
        assert np.array_equal(got_v.astype(bool), want_v), (
            f"{where}\nvalid {got_v.astype(int).tolist()}, expected {want_v.astype(int).tolist()}")
        assert np.array_equal(got_l[want_v], want_l[want_v]), (
            f"{where}\nlabels of the valid pairs {got_l[want_v].tolist()}, expected {want_l[want_v].tolist()}")
    return "InvDM pairs: all 32 cases agree with mgvn.invdm.invdm_batch"


def _reach_cases(rng):
    def run(curve, oracle, frames=None):
        return {"curve": list(map(float, curve)), "curve_frames": [2000 * (i + 1) for i in range(len(curve))],
                "frames": 2000 * len(curve) if frames is None else frames,
                "final_eval": {"oracle": {"episodes_per_2000_frames": float(oracle)}}}
    yield run([0, 0, 0, 0, 0, 40, 40, 40, 40, 40, 40], 100), 0.25  # smoothing delays the crossing
    yield run([100, 0, 0, 0, 0, 0, 0], 100), 0.25                  # one spike is smoothed away: never
    yield run([30] * 8, 100), 0.25                                  # already there in the first full window
    yield run([0] * 7 + [100], 100, frames=2000 * 7 + 80), 0.1     # a partly filled last window does not count
    yield run([5, 9, 20], 40), 0.5                                  # shorter than the window: not smoothed
    yield run([0] * 4 + [60] * 6 + [0] * 8, 100), 0.25              # reached, then lost: still reached
    yield run([0] * 4 + [50] * 6 + [0] * 6 + [50] * 6, 100), 0.25   # reached twice: the first time counts
    yield run([20] * 7, 40), 0.5                                    # exactly at the target counts
    for _ in range(20):
        n = int(rng.integers(1, 40))
        yield run(np.cumsum(rng.integers(0, 6, n)), int(rng.integers(20, 200))), float(rng.uniform(0.05, 0.9))
    for _ in range(10):  # noisy curves that rise and fall
        n = int(rng.integers(8, 40))
        yield run(rng.integers(0, 60, n), 100), float(rng.uniform(0.1, 0.4))


def check_frames_to_reach(fn) -> str:
    """``fn(result, fraction) -> int | None``, compared with :func:`mgvn.experiments.frames_to_reach`."""
    rng = np.random.default_rng(5)
    cases = list(_reach_cases(rng))
    for k, (r, f) in enumerate(cases):
        want, got = frames_to_reach(r, f), fn(dict(r), f)
        assert (got is None) == (want is None) and (want is None or int(got) == want), (
            f"case {k}: curve={r['curve']}, frames={r['frames']}, "
            f"oracle={r['final_eval']['oracle']['episodes_per_2000_frames']}, fraction={f:.3f}\n"
            f"got {got}, expected {want}")
    return f"frames to reach: all {len(cases)} cases agree with mgvn.experiments.frames_to_reach"


def _branch_cases(rng):
    # (branches, n, in, out, scene): unsorted scenes, one sample, a scene with no sample, square layers
    yield 2, 4, 3, 3, [1, 0, 0, 1]
    yield 3, 5, 4, 2, [2, 2, 0, 2, 0]  # scene 1 has no sample
    yield 3, 1, 2, 2, [1]
    yield 4, 6, 5, 5, [3, 2, 1, 0, 3, 1]
    for _ in range(12):
        S, n = int(rng.integers(2, 5)), int(rng.integers(1, 9))
        d = int(rng.integers(2, 6))
        yield S, n, d, int(rng.choice([d, int(rng.integers(1, 6))])), rng.integers(0, S, n).tolist()


def check_branch_selection(fn) -> str:
    """``fn(x (n, in), weight (S, in, out), bias (S, out), scene (n,) long) -> (n, out)``: sample ``i`` through branch ``scene[i]``.

    Compared with :class:`mgvn.nets.BranchedLinear`: the outputs, and the gradients of
    each sample's output w.r.t. the weights and biases (``torch.autograd.grad``), which
    must reach only the branch of that sample's scene.
    """
    rng = np.random.default_rng(6)
    cases = list(_branch_cases(rng))
    for k, (S, n, d_in, d_out, scene) in enumerate(cases):
        layer = BranchedLinear(S, d_in, d_out)
        with torch.no_grad():
            layer.bias.normal_()  # biases that differ between branches
        x = torch.tensor(rng.normal(size=(n, d_in)), dtype=torch.float32)
        s = torch.tensor(scene)
        where = f"case {k}: {S} branches, scene={scene}, x of shape {(n, d_in)}, weight {(S, d_in, d_out)}"
        want = layer(x, s)
        w, b = layer.weight.detach().clone().requires_grad_(True), layer.bias.detach().clone().requires_grad_(True)
        got = fn(x.clone(), w, b, s.clone())
        assert isinstance(got, torch.Tensor), f"{where}\nreturn a torch tensor, got {type(got).__name__}"
        assert tuple(got.shape) == (n, d_out), f"{where}\nshape {tuple(got.shape)}, expected {(n, d_out)}"
        assert torch.allclose(got, want, atol=1e-5), (
            f"{where}\ngot {np.round(got.detach().numpy(), 3).tolist()}\nexpected {np.round(want.detach().numpy(), 3).tolist()}")
        assert got.requires_grad, f"{where}\nthe output carries no gradient: compute it from weight and bias"
        for i in range(n):
            gw, gb = torch.autograd.grad(got[i].sum(), (w, b), retain_graph=True, allow_unused=True)
            gw = torch.zeros_like(w) if gw is None else gw
            gb = torch.zeros_like(b) if gb is None else gb
            others = [j for j in range(S) if j != scene[i]]
            assert float(gw[others].abs().sum() + gb[others].abs().sum()) == 0.0, (
                f"{where}\nthe gradient of sample {i} (scene {scene[i]}) reaches branch(es) "
                f"{[j for j in others if gw[j].abs().sum() + gb[j].abs().sum() > 0]}")
            assert torch.allclose(gw[scene[i]], x[i].unsqueeze(1).expand(d_in, d_out), atol=1e-5) and \
                torch.allclose(gb[scene[i]], torch.ones(d_out)), (
                    f"{where}\nthe gradient of sample {i} w.r.t. its branch (scene {scene[i]}) is not that of "
                    "x[i] @ weight[s] + bias[s]")
    return f"branch selection: all {len(cases)} cases agree with mgvn.nets.BranchedLinear, outputs and gradients"


def check_per_scene_parameters(names) -> str:
    """``names``: the parameter names of a :class:`~mgvn.nets.MultigoalNet` that have one copy per scene.

    Compared with the multibranch network's branched layers (:class:`~mgvn.nets.BranchedLinear`).
    """
    net = MultigoalNet(branches=2)
    branched = {n for n, m in net.named_modules() if isinstance(m, BranchedLinear)}
    want = {f"{m}.{p}" for m in branched for p in ("weight", "bias")}
    all_names = {n for n, _ in net.named_parameters()}
    got = set(names)
    unknown = sorted(got - all_names)
    assert not unknown, f"not parameters of MultigoalNet: {unknown} (see dict(net.named_parameters()))"
    shared = sorted(got - want)
    assert not shared, f"shared by every scene, not per scene: {shared}"
    missing = sorted(want - got)
    assert not missing, f"also per scene: {missing}"
    return f"per-scene parameters: all {len(want)} named, none of the shared ones"


# ------------------------------------------------------------------ chapter 7: the generalisation model

def _loop_cases(rng: np.random.Generator) -> list[list[int]]:
    """Walks whose revisits fall on every class boundary (gaps 1, 9, 10, 11, 99, 100, 101), revisits
    measured from the last visit and the first apart, and random walks over few states."""
    cases = []
    for gap in (1, 9, 10, 11, 99, 100, 101, 250):
        cases.append([7] + list(range(100, 100 + gap - 1)) + [7])  # state 7 again after exactly `gap` steps
    cases.append([5] + list(range(200, 299)) + [5] + list(range(300, 349)) + [5])  # last visit 50 ago, first 150
    cases.append([4, 4, 4, 9, 4])
    for n in (30, 150, 400):
        cases.append(rng.integers(0, 12, n).tolist())
    return cases


def check_loop_labels(fn) -> str:
    """``fn(states) -> labels``: each step's loop-closure class (Sec. IV-B) from the episode's own memory.

    ``states: list[int]`` one episode's states; a label is 0 (last visit fewer than 10 steps
    ago), 1 (10 to 100), 2 (more than 100) or 3 (first visit). Compared with
    :func:`mgvn.generalisation.loop_closure_labels`.
    """
    from .generalisation import loop_closure_labels

    cases = _loop_cases(np.random.default_rng(7))
    for k, states in enumerate(cases):
        want = loop_closure_labels(states)
        got = np.asarray(fn(list(states))).reshape(-1)
        assert len(got) == len(want), f"case {k}: {len(got)} labels for {len(want)} steps"
        bad = np.flatnonzero(got != want)
        if len(bad):
            t = int(bad[0])
            earlier = [i for i in range(t) if states[i] == states[t]]
            seen = (f"last seen at step {earlier[-1]} ({t - earlier[-1]} steps before)" if earlier
                    else "never seen before")
            raise AssertionError(f"case {k}, step {t}: state {states[t]} is {seen}; got label {int(got[t])}, "
                                 f"expected {int(want[t])}")
    return f"loop-closure labels: all {len(cases)} episodes agree with mgvn.generalisation.loop_closure_labels"


def check_matching_label(fn) -> str:
    """``fn(distance) -> label``: the state-target matching class of two states ``distance`` steps apart (Sec. IV-C).

    0 (fewer than 10 steps), 1 (10 to 29), 2 (30 or more). Compared with
    :func:`mgvn.generalisation.matching_label` at every distance from 0 to 200.
    """
    from .generalisation import matching_label

    for d in range(201):
        got, want = int(fn(d)), matching_label(d)
        assert got == want, f"distance {d}: got label {got}, expected {want}"
    return "matching labels: all 201 distances (0 to 200) agree with mgvn.generalisation.matching_label"


# ------------------------------------------------------------------ Fig. 7's baselines (chapter 6)

def check_intrinsic_reward(fn) -> str:
    """``fn(predicted (B, D), actual (B, D), eta) -> (B,)``: ICM's bonus ``eta / 2 * ||predicted - actual||^2``.

    Pathak et al. Eq. 6 as :func:`mgvn.baselines.icm.forward_error` computes it (times ``eta``):
    one value per transition, the squared error summed over the features (not averaged),
    and halved.
    """
    from .baselines.icm import ICM, forward_error

    cases = [(torch.tensor([[1.0, 2.0], [0.0, 0.0]]), torch.tensor([[0.0, 0.0], [0.0, 3.0]]), 0.1)]  # 0.25, 0.45
    rng = np.random.default_rng(7)
    for _ in range(10):
        b, d = int(rng.integers(1, 6)), int(rng.integers(1, 300))
        cases.append((torch.tensor(rng.normal(size=(b, d))), torch.tensor(rng.normal(size=(b, d))),
                      float(rng.uniform(0.001, 1.0))))

    class _Given(ICM):  # forward_error reads the prediction from the ICM: hand it the case's prediction
        def __init__(self, predicted):
            torch.nn.Module.__init__(self)
            self._p = predicted

        def predict_next(self, phi_t, actions):
            return self._p

    for k, (pred, actual, eta) in enumerate(cases):
        want = eta * forward_error(_Given(pred), actual, actual, torch.zeros(len(pred), dtype=torch.long))
        got = torch.as_tensor(fn(pred.clone(), actual.clone(), eta), dtype=want.dtype)
        assert got.shape == want.shape, (f"case {k}: shape {tuple(got.shape)}, expected {tuple(want.shape)} "
                                         "(one bonus per transition)")
        assert torch.allclose(got, want, rtol=1e-5, atol=1e-9), (
            f"case {k} (B={pred.shape[0]}, D={pred.shape[1]}, eta={eta:.3g}): got "
            f"{np.round(got.numpy(), 5).tolist()}, expected {np.round(want.numpy(), 5).tolist()}")
    return f"ICM's intrinsic reward: all {len(cases)} cases agree with eta * mgvn.baselines.icm.forward_error"


def future_relabels(next_states, goal_candidates=None) -> list[tuple[int, int, float]]:
    """Every ``(step, goal, reward)`` that HER's "future" strategy can draw for one episode, in order.

    Step ``t`` may take as its goal the state reached at any step ``j >= t`` (itself included)
    that qualifies as a goal (``goal_candidates``; ``None``: any state), each distinct goal once;
    the reward is 1 when step ``t``'s own next state is that goal. :func:`mgvn.baselines.her.her_relabel`
    draws ``k`` of them per step.
    """
    nxt = [int(s) for s in next_states]
    ok = (lambda s: True) if goal_candidates is None else (lambda s, c=set(map(int, goal_candidates)): s in c)
    out = []
    for t in range(len(nxt)):
        for g in sorted({s for s in nxt[t:] if ok(s)}):
            out.append((t, g, 1.0 if nxt[t] == g else 0.0))
    return out


def _her_cases(rng):
    yield [4, 5, 6], None
    yield [4, 5, 6, 5], [5]
    yield [2, 2, 7], [2, 7, 9]
    yield [3, 8, 1], [9]  # no state qualifies: nothing to relabel
    for _ in range(30):
        T = int(rng.integers(1, 10))
        cand = None if rng.random() < 0.3 else sorted(rng.choice(10, size=int(rng.integers(1, 6)), replace=False).tolist())
        yield rng.integers(0, 10, T).tolist(), cand


def check_her_future(fn) -> str:
    """``fn(next_states, goal_candidates) -> list of (step, goal, reward)``: every relabelling HER's "future" may draw.

    Compared, as sets, with :func:`future_relabels`. The goal of step ``t`` comes from the
    states reached at steps ``j >= t``: at ``j = t`` the relabelled transition reaches its
    goal, the rewarded transitions HER exists for.
    """
    rng = np.random.default_rng(8)
    cases = list(_her_cases(rng))
    for k, (nxt, cand) in enumerate(cases):
        want = {(t, g, float(r)) for t, g, r in future_relabels(nxt, cand)}
        got = {(int(t), int(g), float(r)) for t, g, r in fn(list(nxt), None if cand is None else list(cand))}
        where = f"case {k}: next_states={nxt}, goal_candidates={cand}"
        assert got <= want, f"{where}\nthese cannot be drawn: {sorted(got - want)}"
        assert got == want, f"{where}\nmissing: {sorted(want - got)}"
    return f"HER 'future' relabelling: all {len(cases)} episodes agree with mgvn.exercises.future_relabels"


def check_td_targets(fn) -> str:
    """``fn(rewards (B,), terminated (B,) bool, next_q (B, 3), gamma) -> (B,)``: DQN's one-step targets.

    ``y = r + gamma * max_a' next_q[a'] * (1 - terminated)`` as :func:`mgvn.baselines.dqn.td_targets`
    computes it: the best action's value (not the mean, not the first), and no bootstrap past
    a reached goal. The first case is by hand: rewards ``[0, 1, 0]``, terminated ``[F, T, F]``,
    ``next_q [[0.1, 0.5, 0.2], [0.9, 0.9, 0.9], [-0.2, -0.1, -0.3]]``, gamma 0.9 ->
    ``[0.45, 1.0, -0.09]``.
    """
    from .baselines.dqn import td_targets

    cases = [(torch.tensor([0.0, 1.0, 0.0]), torch.tensor([False, True, False]),
              torch.tensor([[0.1, 0.5, 0.2], [0.9, 0.9, 0.9], [-0.2, -0.1, -0.3]]), 0.9)]
    rng = np.random.default_rng(11)
    for _ in range(10):
        b = int(rng.integers(1, 40))
        done = torch.from_numpy(rng.random(b) < 0.3)
        cases.append((done.float() * torch.from_numpy(rng.random(b) < 0.8).float(), done,
                      torch.from_numpy(rng.normal(size=(b, 3))), float(rng.uniform(0.5, 0.999))))
    for k, (r, done, next_q, gamma) in enumerate(cases):
        want = td_targets(r.double(), done, next_q.double(), gamma)
        got = torch.as_tensor(fn(r.clone(), done.clone(), next_q.clone(), gamma), dtype=torch.float64)
        assert got.shape == want.shape, f"case {k}: shape {tuple(got.shape)}, expected {tuple(want.shape)} (one target per transition)"
        assert torch.allclose(got, want, rtol=1e-5, atol=1e-6), (
            f"case {k} (B={len(r)}, gamma={gamma:.3g}): got {np.round(got.numpy(), 4).tolist()[:6]}, "
            f"expected {np.round(want.numpy(), 4).tolist()[:6]}")
    return f"DQN's targets: all {len(cases)} cases agree with mgvn.baselines.dqn.td_targets"
