"""The InvDM-pairs checker accepts the reference and rejects typical mistakes."""

import numpy as np
import pytest
import torch

from mgvn import exercises
from mgvn.invdm import invdm_batch


def reference(actions, dones, prev_action, prev_done, first):
    T, B = actions.shape
    feats = torch.zeros(T, B, 1)
    _, _, labels, valid = invdm_batch(feats, torch.tensor(actions), torch.tensor(dones),
                                      None if first else torch.zeros(B, 1), torch.tensor(prev_action),
                                      torch.tensor(prev_done))
    return labels.numpy(), valid.numpy()


def test_the_reference_is_accepted():
    assert "agree" in exercises.check_invdm_pairs(reference)


def test_labelling_pair_t_with_a_t_is_rejected():
    # the most common slip: the action taken *at* x_t instead of the one that led *to* it
    def same_step(actions, dones, prev_action, prev_done, first):
        labels, valid = reference(actions, dones, prev_action, prev_done, first)
        return actions, valid

    with pytest.raises(AssertionError, match="labels of the valid pairs"):
        exercises.check_invdm_pairs(same_step)


def test_pairs_across_an_episode_reset_are_rejected():
    def keeps_resets(actions, dones, prev_action, prev_done, first):
        labels, valid = reference(actions, dones, prev_action, prev_done, first)
        valid = np.ones_like(valid)
        if first:
            valid[0] = False
        return labels, valid

    with pytest.raises(AssertionError, match="case 0"):
        exercises.check_invdm_pairs(keeps_resets)


def test_the_first_rollout_has_no_pair_zero():
    def uses_pair_zero(actions, dones, prev_action, prev_done, first):
        labels, valid = reference(actions, dones, prev_action, prev_done, False)
        return labels, valid

    with pytest.raises(AssertionError, match="first=True"):
        exercises.check_invdm_pairs(uses_pair_zero)
