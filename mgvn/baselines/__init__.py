"""The baselines of Fig. 7 (Sec. V-C), each one module on the environments, curve, checkpoints and result
files of A3C (:mod:`mgvn.runs`), run by the same grid runner (:mod:`mgvn.runner`):

- :mod:`mgvn.baselines.dqn`: goal-conditioned DQN (Mnih et al. 2015), ``method="dqn"``, and with
  hindsight relabelling, ``method="dqn+her"`` (Andrychowicz et al. 2017, :mod:`mgvn.baselines.her`);
- :mod:`mgvn.baselines.icm`: the intrinsic curiosity module (Pathak et al. 2017), its losses and reward;
  the A3C trainer runs it as ``A3CConfig(method="icm")`` (:meth:`mgvn.a3c.Learner.curiosity`);
- :mod:`mgvn.baselines.tdvn`: the target-driven siamese actor-critic (Zhu et al. 2017) over frozen features,
  its synchronous learner (``train``) and policy (``TdVNPolicy``), ``method="tdvn"``.
"""

from .dqn import DQNConfig, GoalQNetwork, QPolicy, train  # noqa: F401
from .her import GoalNavigationEnv, her_relabel  # noqa: F401
