"""Active object exploration (envs/active_objects): Double DQN on the factored dueling transformer.

The loss is Double DQN's unchanged: ``build_policy`` gives the ``FactoredDuelingTransformer`` for
``active_dueling``, and that network already returns the value of the clamped move (stay) for an
infeasible position action, so the Q(s, a) gathered for an epsilon-greedy infeasible action is the
value of what the env executed, and the target's argmax never picks an infeasible one. The class
exists for its name in logs and checkpoints.
"""

from __future__ import annotations

from lookout.learner.losses.double_dqn import DoubleDQN


class ActiveDuelingDQN(DoubleDQN):
    name = "active_dueling"
