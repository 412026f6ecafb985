"""Health of a trained network's features: dead ReLU units, activation scale, policy sharpness.

A ReLU unit that outputs 0 on every view of the scene is *dead*: no gradient
reaches its weights again, so what it would have encoded is lost for good. A
fresh :class:`~mgvn.nets.MultigoalNet` has 5-27% of its 256 encoder units dead on
the Bathroom (20 seeds, median 20%; the views of one room are alike). Under PyTorch's default
initialisation training killed 60-100% of them (Chapters 2 and 3).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from .nets import MultigoalNet


@torch.no_grad()
def feature_health(net: MultigoalNet, observations: torch.Tensor | np.ndarray, goals, branch: int | None = None) -> dict:
    """Statistics of the network's features over every view of a scene.

    ``observations: (N, 84, 84, 3) uint8`` (a scene's observation table);
    ``goals``: goal states (indices into it). Each view is paired with the goals
    in turn for ``h_a`` and the policy (the LSTM state is zero).

    Returns fractions of dead units in the encoder output ``f`` (256) and in
    ``h_a`` (256), their mean activations, and the mean largest action
    probability (1/3 uniform, 1 deterministic). ``branch``: the scene's branch of a
    multibranch network (its index among the run's scenes).
    """
    branch = branch if net.branches > 1 else None
    with warnings.catch_warnings():  # a read-only table: nothing here writes to it
        warnings.simplefilter("ignore", UserWarning)
        obs = torch.as_tensor(np.asarray(observations))
    goals = torch.as_tensor(np.asarray(goals, dtype=np.int64))
    if obs.ndim != 4 or obs.shape[-1] != 3:
        raise ValueError(f"observations must be (N, H, W, 3), got {tuple(obs.shape)}")
    if len(goals) == 0 or int(goals.min()) < 0 or int(goals.max()) >= len(obs):
        raise ValueError(f"goals must be 1 or more states in [0, {len(obs)}), got {goals.tolist()}")
    f = net.encoder(obs, branch)  # (N, 256)
    f_goal = f[goals]  # (G, 256)
    n, g = len(f), len(goals)
    f_s = f.repeat_interleave(g, 0)  # (N*G, 256): every view with every goal
    h_a = net.h_a(f_s, f_goal.repeat(n, 1), branch)
    logits, _ = net.heads(h_a, torch.zeros(len(h_a), net.hidden), branch)
    return {"encoder_dead": float((f > 0).any(0).logical_not().float().mean()),
            "h_a_dead": float((h_a > 0).any(0).logical_not().float().mean()),
            "encoder_mean": float(f.mean()), "h_a_mean": float(h_a.mean()),
            "policy_max_prob": float(torch.softmax(logits, -1).max(-1).values.mean())}


def trace_training(cfg, every_frames: int = 8000, scene=None, progress: bool = False) -> list[dict]:
    """Train ``cfg`` (an :class:`~mgvn.a3c.A3CConfig`) and record the network's health as it goes.

    Every ``every_frames`` frames one row: the frames so far, episodes per 2000
    frames over the window, the window's mean policy entropy (per sample, in nats;
    ln 3 = 1.099 is uniform), mean gradient norm before clipping, mean InvDM
    accuracy (None without InvDM), and :func:`feature_health` of the shared network
    over every view of the scene.
    """
    from .a3c import _prepare, train

    if not isinstance(every_frames, int) or every_frames < 1:
        raise ValueError(f"every_frames must be a positive integer, got {every_frames!r}")
    scene, goals = _prepare(cfg, scene)
    views, health_goals, branch = scene.observations, goals, None
    if cfg.num_branches > 1:  # a multibranch network: the health of the first scene's branch, on its views
        where, local = scene.local_ids(goals)
        views, health_goals, branch = scene.scenes[0].observations, local[where == 0], 0
    rows: list[dict] = []
    window = {"start": 0, "episodes": 0, "entropy": [], "grad_norm": [], "invdm_acc": []}

    def record(frames, s, net):
        window["episodes"] += s["episodes"]
        window["entropy"].append(s["entropy"])
        window["grad_norm"].append(s["grad_norm"])
        if s.get("invdm_acc") is not None and s["invdm_acc"] == s["invdm_acc"]:
            window["invdm_acc"].append(s["invdm_acc"])
        if frames - window["start"] >= every_frames or frames >= cfg.total_frames:
            n = frames - window["start"]
            rows.append({"frames": int(frames), "episodes_per_2000_frames": 2000 * window["episodes"] / n,
                         "entropy": float(np.mean(window["entropy"])), "grad_norm": float(np.mean(window["grad_norm"])),
                         "invdm_acc": float(np.mean(window["invdm_acc"])) if window["invdm_acc"] else None,
                         **feature_health(net, views, health_goals, branch)})
            window.update(start=frames, episodes=0, entropy=[], grad_norm=[], invdm_acc=[])

    train(cfg, progress=progress, scene=scene, callback=record)
    return rows


def trace_gradients(cfg, every_frames: int = 4000, scene=None, progress: bool = False) -> list[dict]:
    """Train ``cfg`` with one synchronous learner and measure how A3C and the InvDM share the encoder and ``h_a``.

    At every update the probe takes each loss's gradient on its own (``torch.autograd.grad``),
    then lets the learner update as ``cfg`` says. Every ``every_frames`` frames one row with
    the medians over the window's updates of, in the shared layers (encoder and ``h_a``):

    - ``a3c_norm``, ``invdm_norm``: each loss's gradient norm before clipping, the InvDM's
      as it enters the update (times ``invdm_coef`` under ``joint``);
    - ``a3c_clip_scale``: the factor clipping multiplied A3C's gradient by there;
    - ``a3c_step``, ``invdm_step``: the norm of the RMSProp step each loss's clipped
      gradient made there;
    - ``a3c_step_alone``: the step A3C's gradient would have made with its own clip and RMSProp
      statistics of its own clipped gradients alone (kept beside the real ones), and
      ``a3c_step_ratio``: ``a3c_step / a3c_step_alone`` (1 when the InvDM takes nothing from A3C);

    and the window's episodes per 2000 frames, mean policy entropy and InvDM accuracy.
    ``cfg.num_workers`` must be 1 (the probe runs in this process).
    """
    from .a3c import Learner, SharedRMSprop, _prepare, make_optimizers, observation_tensor, separate_invdm
    from .flatparams import as_flat, flatten_parameters_

    if cfg.num_workers != 1:
        raise ValueError(f"trace_gradients runs one synchronous learner: num_workers must be 1, got {cfg.num_workers}")
    if not isinstance(every_frames, int) or every_frames < 1:
        raise ValueError(f"every_frames must be a positive integer, got {every_frames!r}")
    scene, goals = _prepare(cfg, scene)
    torch.manual_seed(cfg.seed)
    shared = MultigoalNet(init=cfg.init)
    flatten_parameters_(shared)
    params = list(shared.parameters())
    opt, invdm_opt = make_optimizers(cfg, params, SharedRMSprop.make_state(params),
                                     SharedRMSprop.make_state(params) if separate_invdm(cfg) else None)
    offsets = np.cumsum([0] + [p.numel() for p in params])
    index = {id(p): k for k, p in enumerate(params)}
    trunk = torch.zeros(int(offsets[-1]), dtype=torch.bool)  # the encoder and h_a in the flat vector
    for p in shared.clip_groups()["shared"]:
        k = index[id(p)]
        trunk[offsets[k]:offsets[k + 1]] = True
    alone_v = torch.zeros(int(trunk.sum()))  # RMSProp statistics of A3C's own clipped trunk gradient
    updates: list[dict] = []

    def clip_scale(g: torch.Tensor) -> float:
        return min(1.0, cfg.max_grad_norm / (float(torch.linalg.vector_norm(g)) + 1e-6))

    def rms_step(lr: float, g: torch.Tensor, v: torch.Tensor) -> float:
        denom = (v + cfg.rmsprop_eps).sqrt() if cfg.eps_inside_sqrt else v.sqrt() + cfg.rmsprop_eps
        return float(torch.linalg.vector_norm(lr * g / denom))

    class Probe(Learner):
        def apply_gradients(self, a3c_loss, invdm_loss=None):
            local = list(self.net.parameters())

            def grad(loss):
                gs = torch.autograd.grad(loss, local, retain_graph=True, allow_unused=True)
                return torch.cat([(g if g is not None else torch.zeros_like(p)).flatten() for g, p in zip(gs, local)])

            g_a = grad(a3c_loss)[trunk]
            g_i = grad(invdm_loss)[trunk] if invdm_loss is not None else torch.zeros_like(g_a)
            out = super().apply_gradients(a3c_loss, invdm_loss)  # the real update
            v = as_flat(opt.square_avg)[trunk]
            s_alone = clip_scale(g_a)
            alone_v.mul_(cfg.rmsprop_alpha).addcmul_(s_alone * g_a, s_alone * g_a, value=1 - cfg.rmsprop_alpha)
            row = {"a3c_norm": float(torch.linalg.vector_norm(g_a)),
                   "a3c_step_alone": rms_step(cfg.lr, s_alone * g_a, alone_v)}
            if invdm_loss is None:
                row.update(invdm_norm=0.0, a3c_clip_scale=s_alone, a3c_step=rms_step(cfg.lr, s_alone * g_a, v),
                           invdm_step=0.0)
            elif invdm_opt is None:  # joint: one clip of the sum, one set of statistics
                g_i = cfg.invdm_coef * g_i
                s = clip_scale(g_a + g_i)
                row.update(invdm_norm=float(torch.linalg.vector_norm(g_i)), a3c_clip_scale=s,
                           a3c_step=rms_step(cfg.lr, s * g_a, v), invdm_step=rms_step(cfg.lr, s * g_i, v))
            else:  # separate: each its own clip and statistics
                s_i = clip_scale(g_i)
                row.update(invdm_norm=float(torch.linalg.vector_norm(g_i)), a3c_clip_scale=s_alone,
                           a3c_step=rms_step(cfg.lr, s_alone * g_a, v),
                           invdm_step=rms_step(invdm_opt.lr, s_i * g_i, as_flat(invdm_opt.square_avg)[trunk]))
            row["a3c_step_ratio"] = row["a3c_step"] / max(row["a3c_step_alone"], 1e-30)
            updates.append(row)
            return out

    torch.set_num_threads(max(1, cfg.threads_per_worker or 1))
    learner = Probe(cfg, 0, scene, observation_tensor(scene), goals, shared, opt, invdm_optimizer=invdm_opt)
    rows: list[dict] = []
    frames, start, episodes, entropy, acc = 0, 0, 0, [], []
    keys = ("a3c_norm", "invdm_norm", "a3c_clip_scale", "a3c_step", "invdm_step", "a3c_step_alone", "a3c_step_ratio")
    while frames < cfg.total_frames:
        s = learner.rollout_and_update()
        frames += s["frames"]
        episodes += s["episodes"]
        entropy.append(s["entropy"])
        if s.get("invdm_acc") is not None and s["invdm_acc"] == s["invdm_acc"]:
            acc.append(s["invdm_acc"])
        if frames - start >= every_frames or frames >= cfg.total_frames:
            window = updates[-len(entropy):]
            rows.append({"frames": int(frames), "episodes_per_2000_frames": 2000 * episodes / (frames - start),
                         "entropy": float(np.mean(entropy)), "invdm_acc": float(np.mean(acc)) if acc else None,
                         "updates": len(window),
                         **{k: float(np.median([u[k] for u in window])) for k in keys}})
            if progress:
                r = rows[-1]
                print(f"{frames:>8,} frames  ep/2000 {r['episodes_per_2000_frames']:6.1f}  a3c |g| {r['a3c_norm']:.3g}  "
                      f"invdm |g| {r['invdm_norm']:.3g}  clip x{r['a3c_clip_scale']:.3g}  "
                      f"A3C step ratio {r['a3c_step_ratio']:.3g}", flush=True)
            start, episodes, entropy, acc = frames, 0, [], []
    return rows
