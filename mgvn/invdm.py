"""Inverse dynamics model, InvDM (Sec. III-C, Eq. 5).

An auxiliary task shared by all goals: from the views before and after a step,
predict the action taken. ``L_a = -sum_i a_i log(a_hat_i)`` (Eq. 5), a
cross-entropy over the three actions. The network part is
:meth:`mgvn.nets.MultigoalNet.invdm_logits`; this module makes the labelled
pairs from a rollout and computes the loss and its accuracy.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def invdm_batch(feats: torch.Tensor, actions: torch.Tensor, dones: torch.Tensor, prev_feat: torch.Tensor | None,
                prev_action: torch.Tensor, prev_done: torch.Tensor):
    """The labelled view pairs of one rollout: ``(before, after, labels, valid)``.

    ``feats: (T, B, F)`` are the features of the views where the actions
    ``actions: (T, B)`` were taken; ``dones: (T, B)`` marks steps that ended an
    episode. Pair ``t`` is ``(x_{t-1}, x_t)`` labelled ``a_{t-1}``; pair 0 takes
    ``x_{-1}, a_{-1}`` from the end of the previous rollout (``prev_feat: (B, F)``,
    ``prev_action``, ``prev_done: (B,)``), so every transition is used once.
    A pair is invalid where the step before it ended an episode (the next view
    is a fresh start, not the outcome of the action), and pair 0 is invalid in
    the first rollout (``prev_feat is None``).
    """
    first = feats[0].detach() if prev_feat is None else prev_feat
    before = torch.cat([first.unsqueeze(0), feats[:-1]])
    labels = torch.cat([prev_action.unsqueeze(0), actions[:-1]])
    valid = torch.cat([(~prev_done).unsqueeze(0), ~dones[:-1]])
    if prev_feat is None:
        valid[0] = False
    return before, feats, labels, valid


def invdm_loss(logits: torch.Tensor, actions: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, float, int]:
    """Eq. 5 averaged over valid pairs: ``(loss, accuracy, number of pairs)``.

    ``logits: (T, B, 3)``, ``actions: (T, B) long``, ``valid: (T, B) bool``.
    """
    n = int(valid.sum())
    if n == 0:
        return logits.sum() * 0.0, float("nan"), 0
    lg, ac = logits[valid], actions[valid]
    loss = F.cross_entropy(lg, ac)
    acc = float((lg.argmax(-1) == ac).float().mean())
    return loss, acc, n
