"""Policy and value networks."""

from egokin.policies.networks import MLP, PPONetworks, make_ppo_networks

__all__ = ["MLP", "PPONetworks", "make_ppo_networks"]
