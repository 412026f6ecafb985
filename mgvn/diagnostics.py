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
def feature_health(net: MultigoalNet, observations: torch.Tensor | np.ndarray, goals) -> dict:
    """Statistics of the network's features over every view of a scene.

    ``observations: (N, 84, 84, 3) uint8`` (a scene's observation table);
    ``goals``: goal states (indices into it). Each view is paired with the goals
    in turn for ``h_a`` and the policy (the LSTM state is zero).

    Returns fractions of dead units in the encoder output ``f`` (256) and in
    ``h_a`` (256), their mean activations, and the mean largest action
    probability (1/3 uniform, 1 deterministic).
    """
    with warnings.catch_warnings():  # a read-only table: nothing here writes to it
        warnings.simplefilter("ignore", UserWarning)
        obs = torch.as_tensor(np.asarray(observations))
    goals = torch.as_tensor(np.asarray(goals, dtype=np.int64))
    if obs.ndim != 4 or obs.shape[-1] != 3:
        raise ValueError(f"observations must be (N, H, W, 3), got {tuple(obs.shape)}")
    if len(goals) == 0 or int(goals.min()) < 0 or int(goals.max()) >= len(obs):
        raise ValueError(f"goals must be 1 or more states in [0, {len(obs)}), got {goals.tolist()}")
    f = net.encoder(obs)  # (N, 256)
    f_goal = f[goals]  # (G, 256)
    n, g = len(f), len(goals)
    f_s = f.repeat_interleave(g, 0)  # (N*G, 256): every view with every goal
    h_a = net.h_a(f_s, f_goal.repeat(n, 1))
    logits, _ = net.heads(h_a, torch.zeros(len(h_a), net.hidden))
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
                         **feature_health(net, scene.observations, goals)})
            window.update(start=frames, episodes=0, entropy=[], grad_norm=[], invdm_acc=[])

    train(cfg, progress=progress, scene=scene, callback=record)
    return rows
