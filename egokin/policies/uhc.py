"""The frozen UHC as a controller: (state, target pose) -> PD targets, wrench.

The later stages drive the humanoid with target poses that do not come from a
motion library: the kinematic policy's next pose (dynamics-regulated training,
estimation), or a kinematic estimate. `UHC` holds what they need of a trained
controller (policy weights, observation statistics, the env's action mapping)
as one pytree, and three pure functions, written for one humanoid (vmap at
the edge), evaluate it:

    action = uhc_action(uhc, qpos, qvel, target_qpos)          # (75,)
    ctrl, wrench = uhc_controls(uhc, action, target_qpos)      # (69,), (6,)
    ctrl, wrench = uhc_control(uhc, qpos, qvel, target_qpos)   # both at once

The observation is `egokin.envs.imitation.observe` of the target's forward
kinematics, exactly what the controller saw in training, so a clip's next
frame as the target reproduces the imitation env.

Shipped format (`save_uhc` / `load_uhc`; `assets/uhc/` by default): `uhc.npz`
(policy weights under '/'-joined names, `normaliser/mean`, `normaliser/m2`,
`normaliser/count`) and `uhc.json` (network sizes, action mapping,
provenance). No orbax needed to load; a few MB.
"""

from __future__ import annotations

import json
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from egokin import kinematics
from egokin.envs.imitation import ImitationConfig, observe, residual_controls
from egokin.io import atomic_save_npz, atomic_write_json
from egokin.model import smpl_constants as C
from egokin.policies.networks import MLP, named_leaves
from egokin.train.normalize import RunningStats, normalize

DEFAULT_DIR = os.path.join(os.path.dirname(os.path.dirname(
    os.path.dirname(os.path.abspath(__file__)))), "assets", "uhc")
FORMAT = "egokin-uhc-1"


@struct.dataclass
class UHC:
  """A trained controller: weights and statistics (leaves), sizes (static)."""

  params: Any  # flax variables of the policy MLP
  normaliser: RunningStats
  hidden_sizes: tuple[int, ...] = struct.field(pytree_node=False)
  activation: str = struct.field(pytree_node=False)
  obs_clip: float = struct.field(pytree_node=False)
  normalize_observations: bool = struct.field(pytree_node=False)
  residual_force_scale: float = struct.field(pytree_node=False)
  residual_force_limit: float = struct.field(pytree_node=False)
  info: tuple = struct.field(pytree_node=False, default=())  # provenance

  @property
  def module(self) -> MLP:
    return MLP(self.hidden_sizes, C.NU + 6, self.activation)

  @property
  def provenance(self) -> dict:
    return dict(self.info)


def uhc_action(uhc: UHC, qpos, qvel, target_qpos) -> jnp.ndarray:
  """The controller's mean action (75,) for the humanoid state (76,), (75,)
  and the target pose (76,) of the next frame."""
  pos, quat = kinematics.forward_kinematics(target_qpos)
  obs = observe(qpos, qvel, target_qpos, pos, quat)
  if uhc.normalize_observations:
    obs = normalize(uhc.normaliser, obs, uhc.obs_clip)
  return uhc.module.apply(uhc.params, obs)


def uhc_controls(uhc: UHC, action, target_qpos):
  """PD targets (69,) and root wrench (6,, heading frame) of an action."""
  return residual_controls(action, target_qpos[7:], uhc.residual_force_scale,
                           uhc.residual_force_limit)


def uhc_control(uhc: UHC, qpos, qvel, target_qpos):
  """`uhc_controls(uhc, uhc_action(...), target_qpos)`."""
  return uhc_controls(uhc, uhc_action(uhc, qpos, qvel, target_qpos),
                      target_qpos)


def from_train_state(ts, ppo_cfg, env_cfg: ImitationConfig = ImitationConfig(),
                     info: dict | None = None) -> UHC:
  """The controller of a PPO `TrainState` (egokin.train.ppo)."""
  return UHC(params=ts.params["policy"], normaliser=ts.normaliser,
             hidden_sizes=tuple(ppo_cfg.policy_hidden_sizes),
             activation=ppo_cfg.activation, obs_clip=float(ppo_cfg.obs_clip),
             normalize_observations=bool(ppo_cfg.normalize_observations),
             residual_force_scale=float(env_cfg.residual_force_scale),
             residual_force_limit=float(env_cfg.residual_force_limit),
             info=tuple(sorted((info or {}).items())))


def from_run(run_dir: str) -> UHC:
  """The controller of the newest checkpoint of a `egokin train uhc` run."""
  from egokin.train import uhc_eval
  from egokin.train import uhc as uhc_run
  import types  # pylint: disable=import-outside-toplevel
  cfg = uhc_eval.run_config(run_dir)
  env = uhc_eval.train_env(cfg, uhc_run.load_motions(cfg.motions))
  fields, step = uhc_eval.restore_networks(run_dir, env.observation_size,
                                           env.action_size, cfg.ppo)
  info = {"run_dir": os.path.abspath(run_dir),
          "iteration": int(step), "run": cfg.to_dict()}
  init = init_record(run_dir)
  if init is not None:
    info["init"] = init
  return from_train_state(types.SimpleNamespace(**fields), cfg.ppo,
                          uhc_run.make_env_config(cfg.env),
                          info={"provenance": json.dumps(info, sort_keys=True)})


def init_record(run_dir: str) -> dict | None:
  """A warm-started run's lineage for its controller's provenance: the
  run's init.json (source, step, fields copied) and, where the source is an
  exported controller, that controller's own provenance under
  "source_provenance" (so a chain of `--init` runs stays readable). None
  for a run trained from scratch."""
  from egokin.train.loop import INIT_FILE  # pylint: disable=import-outside-toplevel
  path = os.path.join(run_dir, INIT_FILE)
  if not os.path.isfile(path):
    return None
  with open(path) as f:
    record = json.load(f)
  source_meta = os.path.join(str(record.get("source", "")), "uhc.json")
  if os.path.isfile(source_meta):
    with open(source_meta) as f:
      prov = json.load(f).get("info", {}).get("provenance")
    if prov is not None:
      record["source_provenance"] = json.loads(prov)
  return record


def _flatten(tree, prefix: str) -> dict[str, np.ndarray]:
  return {f"{prefix}/{name}": np.asarray(leaf, np.float32)
          for name, leaf in named_leaves(tree).items()}


def _unflatten(flat: dict[str, np.ndarray], prefix: str) -> dict:
  tree: dict = {}
  for name, value in flat.items():
    parts = name.split("/")
    if parts[0] != prefix:
      continue
    node = tree
    for p in parts[1:-1]:
      node = node.setdefault(p, {})
    node[parts[-1]] = jnp.asarray(value)
  return tree


def save_uhc(path: str, uhc: UHC, extra: dict | None = None) -> None:
  """Writes PATH/uhc.npz and PATH/uhc.json (atomically)."""
  os.makedirs(path, exist_ok=True)
  arrays = _flatten(uhc.params, "params")
  arrays.update({"normaliser/mean": np.asarray(uhc.normaliser.mean),
                 "normaliser/m2": np.asarray(uhc.normaliser.m2),
                 "normaliser/count": np.asarray(uhc.normaliser.count)})
  atomic_save_npz(os.path.join(path, "uhc.npz"), **arrays)
  meta = {"format": FORMAT, "hidden_sizes": list(uhc.hidden_sizes),
          "activation": uhc.activation, "obs_clip": uhc.obs_clip,
          "normalize_observations": uhc.normalize_observations,
          "residual_force_scale": uhc.residual_force_scale,
          "residual_force_limit": uhc.residual_force_limit,
          "info": uhc.provenance, **(extra or {})}
  atomic_write_json(os.path.join(path, "uhc.json"), meta)


def load_uhc(path: str | None = None) -> UHC:
  """Reads a controller written by `save_uhc` (default: assets/uhc), or the
  newest checkpoint of a `egokin train uhc` run directory."""
  path = DEFAULT_DIR if path is None else str(path)
  if os.path.isfile(os.path.join(path, "run.json")):
    return from_run(path)
  meta_path, npz_path = (os.path.join(path, "uhc.json"),
                         os.path.join(path, "uhc.npz"))
  for p in (meta_path, npz_path):
    if not os.path.isfile(p):
      raise FileNotFoundError(
          f"{p}: missing; a UHC directory holds uhc.json and uhc.npz "
          "(egokin.policies.uhc.save_uhc) or is a `egokin train uhc` run")
  with open(meta_path) as f:
    meta = json.load(f)
  if meta.get("format") != FORMAT:
    raise ValueError(f"{meta_path}: key 'format' is {meta.get('format')!r}, "
                     f"expected {FORMAT!r}")
  with np.load(npz_path) as z:
    flat = {k: z[k] for k in z.files}
  for key in ("normaliser/mean", "normaliser/m2", "normaliser/count"):
    if key not in flat:
      raise KeyError(f"{npz_path}: missing array {key!r}")
  params = _unflatten(flat, "params")
  uhc = UHC(params=params,
            normaliser=RunningStats(
                count=jnp.asarray(flat["normaliser/count"], jnp.float32),
                mean=jnp.asarray(flat["normaliser/mean"]),
                m2=jnp.asarray(flat["normaliser/m2"])),
            hidden_sizes=tuple(meta["hidden_sizes"]),
            activation=meta["activation"], obs_clip=float(meta["obs_clip"]),
            normalize_observations=bool(meta["normalize_observations"]),
            residual_force_scale=float(meta["residual_force_scale"]),
            residual_force_limit=float(meta["residual_force_limit"]),
            info=tuple(sorted(meta.get("info", {}).items())))
  _check_shapes(uhc, npz_path)
  return uhc


def _check_shapes(uhc: UHC, where: str) -> None:
  template = jax.eval_shape(uhc.module.init, jax.random.PRNGKey(0),
                            jnp.zeros((1, uhc.normaliser.mean.shape[0])))
  want = jax.tree.map(lambda x: tuple(x.shape), template)
  try:
    got = jax.tree.map(lambda x: tuple(x.shape), uhc.params)
  except Exception:  # noqa: BLE001
    got = None
  if got != want:
    raise ValueError(f"{where}: policy weights {got} do not match an MLP "
                     f"{uhc.hidden_sizes} over {uhc.normaliser.mean.shape[0]} "
                     f"observations (expected {want})")


def shipped_available(path: str | None = None) -> bool:
  path = DEFAULT_DIR if path is None else path
  return os.path.isfile(os.path.join(path, "uhc.npz"))


__all__ = ["UHC", "uhc_action", "uhc_controls", "uhc_control", "save_uhc",
           "load_uhc", "from_run", "from_train_state", "shipped_available",
           "DEFAULT_DIR"]
