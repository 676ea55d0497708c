"""Gymnasium ids of the paper's four tasks; imports gymnasium only (no torch, no SB3).

``import momentctl`` imports this module, so ``gymnasium.make("momentctl/CircleToCircle-v0",
n_tracked=30, order=4, ...)`` works right away; keyword arguments go to
:class:`momentctl.rl.env.MomentLatentEnv`.
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

#: Gymnasium id -> momentctl task name.
ENV_IDS = {
    "momentctl/CircleToCircle-v0": "circle-to-circle",
    "momentctl/LineToCluster-v0": "line-to-cluster",
    "momentctl/ClusterToTwoClusters-v0": "cluster-to-two-clusters",
    "momentctl/LineToRectangle-v0": "line-to-rectangle",
}


def register_envs() -> None:
    """Register :data:`ENV_IDS` (idempotent). The horizon is enforced by the env itself."""
    for env_id, task_name in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="momentctl.rl.env:MomentLatentEnv", kwargs={"task": task_name})


register_envs()
