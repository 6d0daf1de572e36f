"""PPO training of the UHC: config, losses, the jitted iteration, host loop."""

from egokin.train.config import PPOConfig
from egokin.train.normalize import (RunningStats, init_normalizer, normalize,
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
    "make_update", "normalize", "update_normalizer", "update_sampler",
]
