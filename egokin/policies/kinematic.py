"""The object-aware kinematic policy: init model pi_init and per-step model.

Per-step model pi_step (paper Sec. 3.2): a GRU cell (`step_gru`, 1024) over
the agent-centric input c_t (`agent_centric.agent_centric_input`), then an
MLP (`step_mlp`, [1024, 512, 256]) of the GRU output concatenated with c_t,
to the action a_t (82, layout in `egokin.policies.agent_centric`). With
`residual` the pose part of the action (next heading-free root orientation,
height, hinge angles) is predicted as a change of the current one,
a[6:82] = c[0:76] + MLP(...)[6:82], so an untrained policy holds the pose.
T_finite (`agent_centric.integrate`) turns a_t into q_{t+1}.

Init model pi_init: a GRU (`init_gru`) over the per-frame context
(`agent_centric.context_input`: image features, object pose, camera pose
and motion in the first camera's heading frame, action one-hot), averaged
over (valid) time, then an MLP (`init_mlp`) to the first-frame pose and
velocity (`agent_centric.init_state_from_output`, plus the rest pose as a
prior).

Inputs of both models are standardised by fixed statistics stored with the
parameters (`set_input_stats`; the trainer fits them on ground-truth inputs
of the training takes; stop-gradient, so optimisers leave them alone):

    params = {"step": {"net": flax variables, "mean": (D_c,), "std": (D_c,)},
              "init": {"net": flax variables, "mean": (D_i,), "std": (D_i,)}}

Everything is unbatched (one take / one frame) and vmaps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from egokin import config_json
from egokin import rotations as rot
from egokin.policies import agent_centric as ac
from egokin.policies.networks import ACTIVATIONS, MLP

Params = Any


@dataclasses.dataclass(frozen=True)
class KinPolicyConfig(config_json.JsonConfig):
  """Sizes and input flags of the kinematic policy (FACTS defaults)."""

  feature_dim: int = 512  # D of phi_t (the flow CNN's embedding)
  use_features: bool = True
  use_object: bool = True
  use_camera: bool = True  # False: the "no camera trajectory" ablation
  step_gru: int = 1024
  step_mlp: tuple[int, ...] = (1024, 512, 256)
  init_gru: int = 1024
  init_mlp: tuple[int, ...] = (1024, 512, 256)
  activation: str = "relu"
  residual: bool = True  # pose part of the action relative to the input
  out_scale: float = 0.01  # orthogonal gain of the output layers
  dt: float = ac.DT  # s, T_finite's time step

  def __post_init__(self):
    object.__setattr__(self, "step_mlp", tuple(self.step_mlp))
    object.__setattr__(self, "init_mlp", tuple(self.init_mlp))
    for f in ("feature_dim", "step_gru", "init_gru"):
      if getattr(self, f) < 1:
        raise ValueError(f"KinPolicyConfig.{f} must be >= 1, got "
                         f"{getattr(self, f)}")
    if any(h < 1 for h in self.step_mlp + self.init_mlp):
      raise ValueError("KinPolicyConfig: MLP sizes must be >= 1")
    if self.activation not in ACTIVATIONS:
      raise ValueError(f"KinPolicyConfig.activation must be one of "
                       f"{sorted(ACTIVATIONS)}, got {self.activation!r}")
    if not self.dt > 0:
      raise ValueError(f"KinPolicyConfig.dt must be > 0, got {self.dt}")


class StepNet(nn.Module):
  """GRU cell then MLP of [GRU output, input]: (carry, c) -> (carry, out)."""

  gru: int
  mlp: tuple[int, ...]
  out_size: int
  activation: str
  out_scale: float

  @nn.compact
  def __call__(self, carry, c):
    carry, y = nn.GRUCell(self.gru, name="gru")(carry, c)
    out = MLP(self.mlp, self.out_size, self.activation, self.out_scale,
              name="mlp")(jnp.concatenate([y, c], -1))
    return carry, out


class InitNet(nn.Module):
  """GRU over (T, D) inputs, masked mean over time, MLP -> (out_size,)."""

  gru: int
  mlp: tuple[int, ...]
  out_size: int
  activation: str
  out_scale: float

  @nn.compact
  def __call__(self, x, mask):
    y = nn.RNN(nn.GRUCell(self.gru), name="gru")(x[None])[0]  # (T, H)
    w = mask.astype(y.dtype)[:, None]
    pooled = jnp.sum(y * w, 0) / jnp.maximum(jnp.sum(w), 1.0)
    return MLP(self.mlp, self.out_size, self.activation, self.out_scale,
               name="mlp")(pooled)


class KinematicPolicy(NamedTuple):
  """Pure functions of the kinematic policy (all unbatched).

  init(key) -> params (module docstring; input stats 0 / 1)
  initial_state(params, context, mask=None) -> (qpos0 (76,), qvel0 (75,))
  initial_pose(params, context, mask=None) -> qpos0 (76,)
  initial_carry(params) -> carry (step_gru,)
  step(params, carry, c_t (D_c,)) -> (carry, action_mean (82,))
  predict_next(params, carry, qpos_t (76,), inputs_next)
      -> (carry, qpos_next (76,), action_mean (82,))

  `context` is the take's inputs dict with a leading time axis (T, ...)
  (keys of `agent_centric.agent_centric_input`'s inputs_next); `mask` (T,)
  marks its valid frames (default all).
  """

  cfg: KinPolicyConfig
  input_size: int
  context_size: int
  action_size: int
  init: Callable
  initial_state: Callable
  initial_pose: Callable
  initial_carry: Callable
  step: Callable
  predict_next: Callable


def _standardize(x, stats):
  return ((x - jax.lax.stop_gradient(stats["mean"]))
          / jax.lax.stop_gradient(stats["std"]))


def make_kinematic_policy(cfg: KinPolicyConfig) -> KinematicPolicy:
  """Builds the policy's pure functions for `cfg`."""
  d_c, d_i, d_a = ac.input_size(cfg), ac.context_size(cfg), ac.ACTION_SIZE
  step_net = StepNet(cfg.step_gru, cfg.step_mlp, d_a, cfg.activation,
                     cfg.out_scale)
  init_net = InitNet(cfg.init_gru, cfg.init_mlp, ac.INIT_OUTPUT_SIZE,
                     cfg.activation, cfg.out_scale)
  prior = ac.init_output_prior()

  def init(key):
    ks, ki = jax.random.split(key)
    carry = jnp.zeros((cfg.step_gru,), jnp.float32)
    ones = lambda n: {"mean": jnp.zeros((n,), jnp.float32),
                      "std": jnp.ones((n,), jnp.float32)}
    return {
        "step": {"net": step_net.init(ks, carry, jnp.zeros((d_c,))),
                 **ones(d_c)},
        "init": {"net": init_net.init(ki, jnp.zeros((2, d_i)),
                                      jnp.ones((2,), bool)),
                 **ones(d_i)},
    }

  def initial_state(params, context, mask=None):
    x = ac.context_input(context, cfg)
    if mask is None:
      mask = jnp.ones(x.shape[:1], bool)
    p = params["init"]
    out = init_net.apply(p["net"], _standardize(x, p), mask) + prior
    return ac.init_state_from_output(
        out, jnp.asarray(context["cam_pose"], jnp.float32)[0])

  def initial_pose(params, context, mask=None):
    return initial_state(params, context, mask)[0]

  def initial_carry(params):
    del params
    return jnp.zeros((cfg.step_gru,), jnp.float32)

  def step(params, carry, c_t):
    p = params["step"]
    carry, out = step_net.apply(p["net"], carry, _standardize(c_t, p))
    if cfg.residual:
      out = out.at[6:].add(c_t[:ac.POSE_SIZE])
    return carry, out

  def predict_next(params, carry, qpos_t, inputs_next):
    c_t = ac.agent_centric_input(qpos_t, inputs_next, cfg)
    carry, action = step(params, carry, c_t)
    return carry, ac.integrate(qpos_t, action, cfg.dt), action

  return KinematicPolicy(cfg, d_c, d_i, d_a, init, initial_state,
                         initial_pose, initial_carry, step, predict_next)


def set_input_stats(params: Params, step_mean, step_std, init_mean,
                    init_std) -> Params:
  """params with new input statistics (shapes (D_c,) and (D_i,))."""
  def put(p, mean, std):
    mean, std = jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32)
    if mean.shape != p["mean"].shape or std.shape != p["std"].shape:
      raise ValueError(f"input stats: expected shape {p['mean'].shape}, got "
                       f"{mean.shape} / {std.shape}")
    return {**p, "mean": mean, "std": std}
  return {**params, "step": put(params["step"], step_mean, step_std),
          "init": put(params["init"], init_mean, init_std)}


def perturb_pose(key, qpos, std):
  """qpos (..., 76) plus N(0, std^2) on every entry, quaternion renormalised."""
  q = qpos + std * jax.random.normal(key, qpos.shape, qpos.dtype)
  return q.at[..., 3:7].set(rot.quat_normalize(q[..., 3:7]))


def next_inputs(inputs: Mapping[str, jnp.ndarray]) -> dict[str, jnp.ndarray]:
  """inputs (T, ...) -> the inputs_next of steps t = 0 .. T-2 (frames 1..)."""
  return {k: jnp.asarray(v)[1:] for k, v in inputs.items()}


def rollout(policy: KinematicPolicy, params: Params, qpos0, inputs, *,
            key=None, gt_qpos=None, teacher_prob=0.0, noise_std=0.0,
            return_actions: bool = False):
  """The kinematic closed loop over a take, one `lax.scan`.

  Frame 0 is qpos0; step t (t = 0 .. T-2) feeds pose q_t and the inputs of
  frame t+1 to `predict_next`. The pose fed back is the policy's own, except
  that, when `key` is given, with probability `teacher_prob` the ground
  truth gt_qpos[t] is fed instead (scheduled sampling) and then Gaussian
  noise of `noise_std` is added (`perturb_pose`). Differentiable end to end.

  Args:
    policy, params: the policy.
    qpos0: (76,) first pose.
    inputs: dict of (T, ...) arrays (`agent_centric` inputs).
    key: PRNG key for teacher forcing / noise; None: neither.
    gt_qpos: (T, 76), needed when teacher_prob may be > 0.
    teacher_prob, noise_std: scalars (may be traced).
    return_actions: also return the action means.

  Returns:
    qpos (T, 76), and with return_actions the actions (T-1, 82).
  """
  xs = next_inputs(inputs)
  n = jax.tree.leaves(xs)[0].shape[0]
  gt = (jnp.zeros((n, qpos0.shape[-1]), jnp.float32) if gt_qpos is None
        else jnp.asarray(gt_qpos, jnp.float32)[:-1])
  keys = (jnp.zeros((n, 2), jnp.uint32) if key is None
          else jax.random.split(key, n))

  def body(carry, x):
    h, q = carry
    inp, gt_t, k = x
    if key is not None:
      kt, kn = jax.random.split(k)
      if gt_qpos is not None:
        q = jnp.where(jax.random.uniform(kt) < teacher_prob, gt_t, q)
      q = perturb_pose(kn, q, noise_std)
    h, q_next, a = policy.predict_next(params, h, q, inp)
    return (h, q_next), (q_next, a)

  carry0 = (policy.initial_carry(params), jnp.asarray(qpos0, jnp.float32))
  _, (qs, actions) = jax.lax.scan(body, carry0, (xs, gt, keys))
  qpos = jnp.concatenate([carry0[1][None], qs], 0)
  return (qpos, actions) if return_actions else qpos
