"""The model for scene generalisation (Sec. IV, Fig. 3-5, Eq. 6-7): its network and two auxiliary tasks.

:mod:`.loop_closure` (path closed-loop detection, Eq. 6), :mod:`.matching` (state-target
matching, Eq. 7), :mod:`.net` (Fig. 3 and the five models of Fig. 8), all over frozen
features from :mod:`mgvn.features`.
"""

from .loop_closure import (LOOP_CLASSES, LoopClosureHead, LoopClosureTracker, class_weights, loop_closure_labels,
                           loop_closure_loss, loop_label)
from .matching import MATCH_BOUNDS, MatchingHead, matching_label, matching_labels, matching_loss, sample_matching_pairs
from .net import VARIANTS, GeneralisationNet, RecurrentState, build_variant

__all__ = ["LOOP_CLASSES", "LoopClosureHead", "LoopClosureTracker", "class_weights", "loop_closure_labels",
           "loop_closure_loss", "loop_label", "MATCH_BOUNDS", "MatchingHead", "matching_label", "matching_labels",
           "matching_loss", "sample_matching_pairs", "VARIANTS", "GeneralisationNet", "RecurrentState",
           "build_variant"]
