"""Analytic policy gradients (APG): a feedback policy trained through the exact differentiable swarm.

The swarm model is known and smooth: each robot's position after a step is a closed-form
function of the broadcast inputs and its beta, and the infinite swarm's moments are a
quadrature sum of such positions. :func:`train_apg` backpropagates the infinite swarm's final
RKHS error through the whole episode into a feedback policy. By default the policy observes the
beta law identified online from the tracked robots' motion
(:class:`momentctl.identification.OnlineBetaFilter`) and follows the OCP plan of the most probable
of the design law and a few anchor laws, with a learned correction on top; ``observe_moments``
gives it PPO's observation (the tracked robots' sample moments) as well.

Training episodes are drawn from the randomization family PPO uses too
(:class:`momentctl.rl.randomization.DomainRandomization`; APG's default :data:`APG_FAMILY`);
the observation maps are :mod:`momentctl.latent`'s and the law filter is
:mod:`momentctl.identification`'s.

Modules: :mod:`~momentctl.apg.torch_sim` (torch exact step and ensemble moments),
:mod:`~momentctl.apg.policy` (the MLP), :mod:`~momentctl.apg.train` (the training loop),
:mod:`~momentctl.apg.controller` (:class:`APGController`, save/load). Imports torch.
"""

from .controller import APGController
from .train import APG_FAMILY, Randomization, default_anchors, train_apg

__all__ = ["APGController", "APG_FAMILY", "Randomization", "default_anchors", "train_apg"]
