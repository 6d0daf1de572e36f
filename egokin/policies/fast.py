"""Single-sample inference of the per-step kinematic policy and the UHC with
transposed weights: the same numbers as the Flax modules, faster on CPUs.

A flax `Dense` computes x @ kernel with kernel (in, out); for one sample on
a CPU, XLA's matrix-vector product over that layout ran at half the speed
of kernel^T @ x over a (out, in) array (docs/BENCHMARKS.md, estimation
speed). `pack_step(params)` / `pack_uhc(uhc)` transpose and concatenate the
weights once (the GRU's three input and three recurrent gates into one
matrix each); `step(packed, cfg, carry, c_t)` and `uhc_action(packed, ...)`
then follow `kinematic.StepNet` / `flax.linen.GRUCell` and
`networks.MLP` exactly (tested against them).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from egokin import kinematics
from egokin.envs.imitation import observe
from egokin.policies.networks import ACTIVATIONS
from egokin.train.normalize import normalize


def _mlp_layers(p: dict) -> list[tuple[jnp.ndarray, jnp.ndarray]]:
  """[(kernel^T (out, in), bias)] of a `networks.MLP`'s params, in order."""
  n = len([k for k in p if k.startswith("hidden_")])
  names = [f"hidden_{i}" for i in range(n)] + ["out"]
  return [(jnp.asarray(p[k]["kernel"]).T, jnp.asarray(p[k]["bias"]))
          for k in names]


def _mlp(layers, x, act):
  for w, b in layers[:-1]:
    x = act(w @ x + b)
  w, b = layers[-1]
  return w @ x + b


def pack_step(params) -> dict:
  """Packed weights of `params["step"]` of a kinematic policy."""
  p = params["step"]
  g = p["net"]["params"]["gru"]
  k = lambda n: jnp.asarray(g[n]["kernel"])  # noqa: E731
  return {
      "mean": p["mean"], "std": p["std"],
      "w_i": jnp.concatenate([k("ir"), k("iz"), k("in")], 1).T,
      "b_i": jnp.concatenate([g["ir"]["bias"], g["iz"]["bias"],
                              g["in"]["bias"]]),
      "w_h": jnp.concatenate([k("hr"), k("hz"), k("hn")], 1).T,
      "b_hn": jnp.asarray(g["hn"]["bias"]),
      "mlp": _mlp_layers(p["net"]["params"]["mlp"]),
  }


def step(packed: dict, cfg, carry, c_t):
  """`KinematicPolicy.step` for one sample: (carry, action_mean (82,))."""
  x = (c_t - packed["mean"]) / packed["std"]
  hdim = carry.shape[-1]
  gi = packed["w_i"] @ x + packed["b_i"]
  gh = packed["w_h"] @ carry
  r = jax.nn.sigmoid(gi[:hdim] + gh[:hdim])
  z = jax.nn.sigmoid(gi[hdim:2 * hdim] + gh[hdim:2 * hdim])
  n = jnp.tanh(gi[2 * hdim:] + r * (gh[2 * hdim:] + packed["b_hn"]))
  h = (1.0 - z) * n + z * carry
  out = _mlp(packed["mlp"], jnp.concatenate([h, x]),
             ACTIVATIONS[cfg.activation])
  if cfg.residual:
    out = out.at[6:].add(c_t[:out.shape[0] - 6])
  return h, out


def pack_uhc(uhc) -> dict:
  return {"mlp": _mlp_layers(uhc.params["params"]), "stats": uhc.normaliser}


def uhc_action(packed: dict, uhc, qpos, qvel, target_qpos):
  """`egokin.policies.uhc.uhc_action` for one sample."""
  pos, quat = kinematics.forward_kinematics(target_qpos)
  obs = observe(qpos, qvel, target_qpos, pos, quat)
  if uhc.normalize_observations:
    obs = normalize(packed["stats"], obs, uhc.obs_clip)
  return _mlp(packed["mlp"], obs, ACTIVATIONS[uhc.activation])
