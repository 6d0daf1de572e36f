"""PPO training of the UHC: config, losses, the jitted iteration, host loop."""

from egokin.train.config import PPOConfig
# The function `normalize` is not re-exported: the name is the submodule's.
from egokin.train.normalize import (RunningStats, init_normalizer,
                                    update_normalizer)
from egokin.train.ppo import (TrainState, Transition, compute_gae,
                              compute_ppo_loss, make_eval, make_rollout,
                              make_train, make_train_state, make_train_step,
                              make_update)
from egokin.train.sampling import SamplerState, update_sampler

__all__ = [
    "PPOConfig", "RunningStats", "SamplerState", "TrainState", "Transition",
    "compute_gae", "compute_ppo_loss", "init_normalizer", "make_eval",
    "make_rollout", "make_train", "make_train_state", "make_train_step",
    "make_update", "update_normalizer", "update_sampler",
]
