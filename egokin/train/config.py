"""`PPOConfig`: every setting of a UHC PPO run, frozen, saved as JSON.

Defaults follow the published UHC settings (reference facts, UHC section):
Adam with lr 5e-5 (policy) / 3e-4 (value), gamma = lambda = 0.95, clip 0.2,
10 epochs, ~50k samples per iteration (2048 envs x 24 steps = 49,152),
gradient-norm clip 40, fixed log-std -2.3, observation normalisation clipped
at 5, adaptive start sampling with tau 0.15 mixed 50/50 with uniform.

Command-line overrides: `cfg.replace_from_strings(["num_envs=64",
"policy_hidden_sizes=1024,512"])` type-checks each value against the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import typing
from collections.abc import Iterable

_SAMPLER_MODES = ("value", "success")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  # Batch: num_envs * unroll_length samples per iteration.
  num_envs: int = 2048
  unroll_length: int = 24
  num_minibatches: int = 16
  num_epochs: int = 10
  # Returns and losses.
  gamma: float = 0.95
  lam: float = 0.95
  clip_eps: float = 0.2
  target_kl: float = 0.0  # > 0: skip an iteration's SGD steps past this KL
  value_clip_eps: float = 0.0  # > 0: PPO2-style clipped value loss
  value_loss_coef: float = 1.0
  normalize_advantages: bool = True
  # Optimiser: Adam, separate rates, gradient-norm clip per network.
  policy_lr: float = 5e-5
  value_lr: float = 3e-4
  max_grad_norm: float = 40.0
  # Networks.
  log_std: float = -2.3
  policy_hidden_sizes: tuple[int, ...] = (1024, 512)
  value_hidden_sizes: tuple[int, ...] = (512, 256)
  activation: str = "tanh"
  normalize_observations: bool = True
  obs_clip: float = 5.0
  # Adaptive start sampling (used when the env has `num_starts`).
  use_sampler: bool = True
  sampler_mode: str = "value"
  sampler_temperature: float = 0.15
  sampler_uniform_mix: float = 0.5
  sampler_decay: float = 0.9
  # Run.
  seed: int = 0
  total_iterations: int = 2000
  checkpoint_every: int = 50
  keep_checkpoints: int = 3
  eval_every: int = 0  # 0: no evaluation
  eval_envs: int = 64
  eval_steps: int = 300

  def __post_init__(self):
    positive = ("num_envs", "unroll_length", "num_minibatches", "num_epochs",
                "total_iterations", "checkpoint_every", "keep_checkpoints",
                "eval_envs", "eval_steps")
    for name in positive:
      if getattr(self, name) < 1:
        raise ValueError(f"PPOConfig.{name} must be >= 1, "
                         f"got {getattr(self, name)}")
    if (self.num_envs * self.unroll_length) % self.num_minibatches:
      raise ValueError(
          f"num_envs * unroll_length = {self.num_envs * self.unroll_length} "
          f"is not divisible by num_minibatches = {self.num_minibatches}")
    for name in ("gamma", "lam", "sampler_uniform_mix", "sampler_decay"):
      if not 0.0 <= getattr(self, name) <= 1.0:
        raise ValueError(f"PPOConfig.{name} must be in [0, 1], "
                         f"got {getattr(self, name)}")
    if self.sampler_mode not in _SAMPLER_MODES:
      raise ValueError(f"PPOConfig.sampler_mode must be one of "
                       f"{_SAMPLER_MODES}, got {self.sampler_mode!r}")
    if self.sampler_temperature <= 0:
      raise ValueError("PPOConfig.sampler_temperature must be > 0")
    if self.eval_every < 0:
      raise ValueError("PPOConfig.eval_every must be >= 0")
    if self.target_kl < 0:
      raise ValueError("PPOConfig.target_kl must be >= 0 (0: off)")

  @property
  def batch_size(self) -> int:
    return self.num_envs * self.unroll_length

  @property
  def minibatch_size(self) -> int:
    return self.batch_size // self.num_minibatches

  # JSON ------------------------------------------------------------------

  def to_dict(self) -> dict:
    return {f.name: (list(v) if isinstance(v, tuple) else v)
            for f in dataclasses.fields(self)
            for v in [getattr(self, f.name)]}

  def to_json(self) -> str:
    return json.dumps(self.to_dict(), indent=2, sort_keys=True)

  @classmethod
  def from_dict(cls, d: dict) -> "PPOConfig":
    hints = _field_types()
    unknown = sorted(set(d) - set(hints))
    if unknown:
      raise ValueError(f"unknown PPOConfig keys: {unknown}")
    return cls(**{k: _coerce(k, v, hints[k]) for k, v in d.items()})

  @classmethod
  def from_json(cls, text: str) -> "PPOConfig":
    return cls.from_dict(json.loads(text))

  # Overrides ---------------------------------------------------------------

  def replace_from_strings(self, assignments: Iterable[str]) -> "PPOConfig":
    """Applies `--set key=value` overrides, checking keys and types.

    bool takes true/false/1/0/yes/no; int refuses fractions; tuples of ints
    take "1024,512" or "[1024, 512]".
    """
    hints = _field_types()
    changes = {}
    for item in assignments:
      key, sep, raw = item.partition("=")
      key = key.strip()
      if not sep:
        raise ValueError(f"override {item!r} is not of the form key=value")
      if key not in hints:
        close = difflib.get_close_matches(key, list(hints), n=3)
        hint = f"; did you mean {close}?" if close else ""
        raise ValueError(f"unknown PPOConfig key {key!r}{hint}")
      changes[key] = _parse(key, raw.strip(), hints[key])
    return dataclasses.replace(self, **changes)


def _field_types() -> dict[str, typing.Any]:
  hints = typing.get_type_hints(PPOConfig)
  return {f.name: hints[f.name] for f in dataclasses.fields(PPOConfig)}


def _coerce(key: str, value, tp):
  """Checks a JSON value against the field type (lists -> tuples)."""
  if tp is bool:
    ok = isinstance(value, bool)
  elif tp is int:
    ok = isinstance(value, int) and not isinstance(value, bool)
  elif tp is float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    value = float(value) if ok else value
  elif tp is str:
    ok = isinstance(value, str)
  else:  # tuple[int, ...]
    ok = (isinstance(value, (list, tuple)) and
          all(isinstance(v, int) and not isinstance(v, bool) for v in value))
    value = tuple(value) if ok else value
  if not ok:
    raise TypeError(f"PPOConfig.{key} must be {_type_name(tp)}, "
                    f"got {value!r}")
  return value


def _parse(key: str, raw: str, tp):
  """Parses a command-line string for a field of type `tp`."""
  def fail():
    raise TypeError(f"PPOConfig.{key} must be {_type_name(tp)}, got {raw!r}")
  if tp is bool:
    low = raw.lower()
    if low in ("true", "1", "yes"):
      return True
    if low in ("false", "0", "no"):
      return False
    fail()
  if tp is int:
    try:
      return int(raw)
    except ValueError:
      fail()
  if tp is float:
    try:
      return float(raw)
    except ValueError:
      fail()
  if tp is str:
    return raw
  text = raw.strip("[]() ")
  try:
    return tuple(int(t) for t in text.split(",") if t.strip())
  except ValueError:
    fail()


def _type_name(tp) -> str:
  return {bool: "a bool", int: "an int", float: "a float",
          str: "a string"}.get(tp, "a comma-separated list of ints")
