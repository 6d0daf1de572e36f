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

The image features phi_{t+1} (512 of the 620 inputs of c_t at the FACTS
sizes) do not depend on the simulated state, so their share of the GRU's
input gates and of the MLP's first layer can be computed for a whole take
in one matrix product before the closed loop (`feature_terms`): `pack_step`
keeps those weight columns apart, and `step` given a frame's precomputed
terms reads only the remaining columns per frame (a quarter fewer weights
through memory; per-frame timings in docs/BENCHMARKS.md). Likewise the
GRU's recurrent product W_h h_t depends only on the previous step's carry:
`recurrent_terms` computes it apart, so `estimate_take` dispatches it
(asynchronously) before the frame's physics and the two overlap.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from egokin import kinematics
from egokin.envs.imitation import observe
from egokin.policies import agent_centric as ac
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


def _feature_slice(cfg) -> slice | None:
  """Where phi_{t+1} sits in c_t (None when the policy reads no features)."""
  if not getattr(cfg, "use_features", False):
    return None
  return slice(ac.POSE_SIZE, ac.POSE_SIZE + cfg.feature_dim)


def _drop(w: jnp.ndarray, cols: slice) -> jnp.ndarray:
  return jnp.concatenate([w[:, :cols.start], w[:, cols.stop:]], 1)


def pack_step(params, cfg=None) -> dict:
  """Packed weights of `params["step"]` of a kinematic policy.

  With `cfg` of a policy that reads image features, the feature columns of
  the GRU input weights and of the MLP's first layer go to "w_phi" (with
  their input statistics), for `feature_terms`.
  """
  p = params["step"]
  g = p["net"]["params"]["gru"]
  k = lambda n: jnp.asarray(g[n]["kernel"])  # noqa: E731
  packed = {
      "mean": p["mean"], "std": p["std"],
      "w_i": jnp.concatenate([k("ir"), k("iz"), k("in")], 1).T,
      "b_i": jnp.concatenate([g["ir"]["bias"], g["iz"]["bias"],
                              g["in"]["bias"]]),
      "w_h": jnp.concatenate([k("hr"), k("hz"), k("hn")], 1).T,
      "b_hn": jnp.asarray(g["hn"]["bias"]),
      "mlp": _mlp_layers(p["net"]["params"]["mlp"]),
  }
  cols = None if cfg is None else _feature_slice(cfg)
  if cols is None:
    return packed
  hdim = packed["w_h"].shape[1]
  (w1, b1), rest = packed["mlp"][0], packed["mlp"][1:]
  mlp_cols = slice(hdim + cols.start, hdim + cols.stop)
  packed.update(
      w_i=_drop(packed["w_i"], cols),
      mlp=[(_drop(w1, mlp_cols), b1)] + rest,
      w_phi=jnp.concatenate([packed["w_i"][:, cols], w1[:, mlp_cols]], 0),
      phi_mean=jnp.asarray(p["mean"])[cols],
      phi_std=jnp.asarray(p["std"])[cols])
  return packed


def feature_terms(packed: dict, features: jnp.ndarray) -> jnp.ndarray:
  """The features' share of the GRU input gates and of the MLP's first
  layer: (..., 3H + M1) for features (..., D) (packed with a cfg)."""
  x = (features - packed["phi_mean"]) / packed["phi_std"]
  return x @ packed["w_phi"].T


def recurrent_terms(packed: dict, carry: jnp.ndarray) -> jnp.ndarray:
  """The GRU's recurrent gate pre-activations W_h h (3H,) of a carry: they
  depend on the previous step only, so a caller can compute them while the
  physics of the frame runs (`estimate_take` does)."""
  return packed["w_h"] @ carry


def step(packed: dict, cfg, carry, c_t, terms=None, gh=None):
  """`KinematicPolicy.step` for one sample: (carry, action_mean (82,)).

  With split packed weights (`pack_step(params, cfg)`), `terms` is the
  frame's `feature_terms` of c_t's features (computed here when None).
  `gh`: `recurrent_terms(packed, carry)`, computed here when None.
  """
  x = (c_t - packed["mean"]) / packed["std"]
  hdim = carry.shape[-1]
  act = ACTIVATIONS[cfg.activation]
  if "w_phi" in packed:
    cols = _feature_slice(cfg)
    if terms is None:
      terms = feature_terms(packed, c_t[cols])
    x_in = jnp.concatenate([x[:cols.start], x[cols.stop:]])
    gi = packed["w_i"] @ x_in + packed["b_i"] + terms[:3 * hdim]
    extra = terms[3 * hdim:]
  else:
    x_in = x
    gi = packed["w_i"] @ x + packed["b_i"]
    extra = 0.0
  if gh is None:
    gh = recurrent_terms(packed, carry)
  r = jax.nn.sigmoid(gi[:hdim] + gh[:hdim])
  z = jax.nn.sigmoid(gi[hdim:2 * hdim] + gh[hdim:2 * hdim])
  n = jnp.tanh(gi[2 * hdim:] + r * (gh[2 * hdim:] + packed["b_hn"]))
  h = (1.0 - z) * n + z * carry
  (w1, b1), rest = packed["mlp"][0], packed["mlp"][1:]
  y = w1 @ jnp.concatenate([h, x_in]) + b1 + extra
  out = _mlp(rest, act(y), act) if rest else y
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
