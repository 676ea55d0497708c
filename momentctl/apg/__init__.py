"""Analytic policy gradients (APG): a feedback policy trained through the exact differentiable swarm.

The swarm model is known and smooth: each robot's position after a step is a closed-form
function of the broadcast inputs and its beta, and the infinite swarm's moments are a
quadrature sum of such positions. :func:`train_apg` backpropagates the infinite swarm's final
RKHS error through the whole episode into a policy that observes what PPO's policy observes
(the tracked robots' sample moments and time).

Modules: :mod:`~momentctl.apg.torch_sim` (torch exact step and ensemble moments),
:mod:`~momentctl.apg.policy` (the MLP), :mod:`~momentctl.apg.train` (the training loop),
:mod:`~momentctl.apg.controller` (:class:`APGController`, save/load). Imports torch.
"""

from .controller import APGController
from .train import Randomization, train_apg

__all__ = ["APGController", "Randomization", "train_apg"]
