"""Envs: the `State` / `Env` contract and the envs implementing it."""

from egokin.envs.base import Env, State, supports_sampling, supports_save_state
from egokin.envs.toy import PointTracking

__all__ = ["Env", "PointTracking", "State", "supports_sampling",
           "supports_save_state"]
