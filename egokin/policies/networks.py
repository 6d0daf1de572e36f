"""Flax linen MLPs for PPO: a Gaussian policy with a FIXED log-std, a value MLP.

UHC's policy is a Gaussian whose log-std is a constant (-2.3, sigma ~0.10 rad),
neither learned nor state dependent, so its entropy is a constant and PPO
needs no entropy bonus. Actions are not squashed (the env clips them).

`make_ppo_networks(obs_size, action_size, cfg)` reads `cfg.policy_hidden_sizes`,
`cfg.value_hidden_sizes`, `cfg.activation` and `cfg.log_std`, and returns a
`PPONetworks` of pure functions over params `{'policy': ..., 'value': ...}`.
Observations passed in are already normalised.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATIONS: dict[str, Callable[[jnp.ndarray], jnp.ndarray]] = {
    "tanh": jnp.tanh, "relu": nn.relu, "silu": nn.silu, "elu": nn.elu,
}

Params = Any


class MLP(nn.Module):
  """Dense layers with `activation` between them; orthogonal init."""

  hidden_sizes: Sequence[int]
  out_size: int
  activation: str = "tanh"
  out_scale: float = 1.0  # orthogonal gain of the last layer

  @nn.compact
  def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
    act = ACTIVATIONS[self.activation]
    for i, h in enumerate(self.hidden_sizes):
      x = nn.Dense(h, kernel_init=nn.initializers.orthogonal(math.sqrt(2.0)),
                   name=f"hidden_{i}")(x)
      x = act(x)
    return nn.Dense(self.out_size,
                    kernel_init=nn.initializers.orthogonal(self.out_scale),
                    name="out")(x)


@dataclasses.dataclass(frozen=True)
class PPONetworks:
  """Pure functions of the policy / value networks.

  init(key) -> params {'policy': variables, 'value': variables}
  policy_mean(params, obs (..., obs_size)) -> (..., action_size)
  value(params, obs (..., obs_size)) -> (...,)
  log_prob(mean (..., A), action (..., A)) -> (...,) nats
  sample(key, mean (..., A)) -> (..., A)
  entropy() -> () nats, a constant (fixed log-std)
  """

  obs_size: int
  action_size: int
  log_std: float
  policy_module: MLP
  value_module: MLP

  def init(self, key: jax.Array) -> Params:
    """Params from `key`. Under `jax.vmap` over keys (seeds of a sweep) the
    keys are initialised one after another (`sequential_vmap`, a lax.map),
    each exactly as unbatched: on CPU, jaxlib 0.10's LAPACK kernels split a
    batched QR (the orthogonal init of a layer of >= ~64 x 64) into tasks
    on XLA's intra-op thread pool and block a pool thread until they are
    done, so the policy's and value's batched QRs running at once can
    block every thread of a small pool (2 cores) and deadlock."""
    @jax.custom_batching.sequential_vmap
    def init_one(key):
      kp, kv = jax.random.split(key)
      x = jnp.zeros((1, self.obs_size))
      return {"policy": self.policy_module.init(kp, x),
              "value": self.value_module.init(kv, x)}
    return init_one(key)

  def policy_mean(self, params: Params, obs: jnp.ndarray) -> jnp.ndarray:
    return self.policy_module.apply(params["policy"], obs)

  def value(self, params: Params, obs: jnp.ndarray) -> jnp.ndarray:
    return self.value_module.apply(params["value"], obs)[..., 0]

  def log_prob(self, mean: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
    z = (action - mean) * math.exp(-self.log_std)
    per_dim = -0.5 * z ** 2 - self.log_std - 0.5 * math.log(2.0 * math.pi)
    return jnp.sum(per_dim, axis=-1)

  def sample(self, key: jax.Array, mean: jnp.ndarray) -> jnp.ndarray:
    return mean + math.exp(self.log_std) * jax.random.normal(
        key, mean.shape, mean.dtype)

  def entropy(self) -> jnp.ndarray:
    return jnp.asarray(self.action_size * (
        0.5 + 0.5 * math.log(2.0 * math.pi) + self.log_std), jnp.float32)


def make_ppo_networks(obs_size: int, action_size: int, cfg) -> PPONetworks:
  """Policy MLP (small last layer: actions start near 0) and value MLP."""
  if cfg.activation not in ACTIVATIONS:
    raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, "
                     f"got {cfg.activation!r}")
  policy = MLP(tuple(cfg.policy_hidden_sizes), action_size, cfg.activation,
               out_scale=0.01)
  value = MLP(tuple(cfg.value_hidden_sizes), 1, cfg.activation, out_scale=1.0)
  return PPONetworks(obs_size=obs_size, action_size=action_size,
                     log_std=float(cfg.log_std), policy_module=policy,
                     value_module=value)


def param_name(path) -> str:
  """"a/b/0" of a pytree key path (dict keys, sequence indices): the name
  of a parameter in the shipped .npz assets."""
  return "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)


def named_leaves(tree) -> dict[str, Any]:
  """{param_name(path): leaf} over the leaves of `tree`."""
  return {param_name(path): leaf for path, leaf
          in jax.tree_util.tree_flatten_with_path(tree)[0]}


def load_named_npz(npz: str, template, what: str):
  """The tree of `template` (arrays or shape structs) filled from the .npz
  `npz` written from `named_leaves`, checked leaf by leaf: a missing,
  extra or wrongly shaped key is a `FileFormatError` naming the file, the
  key and both shapes (`what` says what the template is, e.g. "the policy
  of config.json")."""
  import numpy as np  # pylint: disable=import-outside-toplevel

  from egokin import io as eio  # pylint: disable=import-outside-toplevel
  leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
  with np.load(npz, allow_pickle=False) as z:
    stored = {k: z[k] for k in z.files}
  out = []
  for key_path, want in leaves:
    name = param_name(key_path)
    if name not in stored:
      raise eio.FileFormatError(
          f"{npz}: missing key {name!r} (expected shape {tuple(want.shape)} "
          f"for {what})")
    got = stored.pop(name)
    if got.shape != tuple(want.shape):
      raise eio.FileFormatError(
          f"{npz}: key {name!r} has shape {got.shape}, expected "
          f"{tuple(want.shape)} ({what})")
    out.append(jnp.asarray(got, want.dtype))
  if stored:
    raise eio.FileFormatError(f"{npz}: unexpected keys {sorted(stored)} "
                              f"for {what}")
  return jax.tree_util.tree_unflatten(treedef, out)
