"""Health of a trained network's features: dead ReLU units, activation scale, policy sharpness.

A ReLU unit that outputs 0 on every view of the scene is *dead*: no gradient
reaches its weights again, so what it would have encoded is lost for good. A
fresh :class:`~mgvn.nets.MultigoalNet` has 14-23% of its 256 encoder units dead on
the Bathroom (four seeds; the views of one room are alike). Under PyTorch's default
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
