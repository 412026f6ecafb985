"""mgvn: visual navigation with multiple goals (Rao et al., IEEE TNNLS 2021), reproduced.

Layers, lowest first: :mod:`mgvn.scenes` (rooms, renderer, graph of views, AI2-THOR
import), :mod:`mgvn.envs` (gymnasium and batched environments),
:mod:`mgvn.evaluation` (reference policies, metrics), :mod:`mgvn.budget`.
"""

__version__ = "0.1.0"

from .envs import register_envs as _register_envs

_register_envs()
