"""Evaluation of a trained UHC on a split of its motion library.

Each clip is played from its first frame with the mean action until its end
or a fall (mean body-position error > the env's `fall_distance`). Reported
per action class and overall: success rate (the whole clip without a fall),
MPJPE (mm, pelvis-relative), global MPJPE (mm) and acceleration error
(mm/frame^2) of the simulated body positions against the clip, on the frames
played. The scene holds the run's objects and every object the evaluated
clips need (a walk + sit controller meets the platform of a step clip). The
same policy runs on MJX (all clips batched) or on C MuJoCo (one
clip at a time on the CPU); both read observations and PD targets from the
same jitted functions of the env.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from egokin import config_json, kinematics, metrics, physics
from egokin.envs.imitation import ImitationEnv
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.motion.clip import ACTIONS
from egokin.policies.networks import make_ppo_networks
from egokin.train import checkpoint as ckpt_lib
from egokin.train import uhc as uhc_run
from egokin.train.normalize import init_normalizer
from egokin.train.ppo import make_policy_apply, make_train_state


@dataclasses.dataclass(frozen=True)
class Policy:
  env: ImitationEnv
  act: callable  # jitted (obs (B, O)) -> action (B, A), deterministic
  iteration: int


def run_config(run_dir: str):
  run_json = os.path.join(run_dir, "run.json")
  if not os.path.isfile(run_json):
    raise FileNotFoundError(f"{run_dir}: no run.json (not a `egokin train "
                            "uhc` run directory)")
  return uhc_run.load_run_config(run_json)


def train_env(cfg, lib, scene=None):
  """The training env of a run: the checkpoint's shapes are its shapes (a
  grouped run's env state is stored per group, so its template is the
  grouped env; `scene` is then unused)."""
  train_idx = lib.indices("train")
  train_lib = lib.subset(train_idx if train_idx.size
                         else np.arange(lib.num_clips))
  if uhc_run.is_grouped(cfg.env):
    return uhc_run.make_train_env(cfg, train_lib)
  return ImitationEnv(train_lib, uhc_run.make_env_config(cfg.env),
                      scene=scene)


def restore_run(run_dir: str, library=None, scene=None):
  """(TrainState, RunConfig) of the newest checkpoint of a run directory."""
  cfg = run_config(run_dir)
  lib = library if library is not None else uhc_run.load_motions(cfg.motions)
  env = train_env(cfg, lib, scene)
  template = make_train_state(jax.random.PRNGKey(0), env, cfg.ppo)
  restored = ckpt_lib.restore_latest(run_dir, template, env)
  if restored is None:
    raise FileNotFoundError(f"{run_dir}: no checkpoint to evaluate")
  return restored[0], cfg


def restore_networks(run_dir: str, observation_size: int, action_size: int,
                     ppo) -> tuple[dict, int]:
  """({"params", "normaliser"}, step) of the newest checkpoint of a run.

  Only the networks and the normaliser are read: the template is the
  networks' init, so no env is reset (a GPU run config's thousands of envs
  would be, by a whole `make_train_state`), and the rest of a checkpoint
  (the sampler's per-clip state, env states) may have the shapes of another
  library than the one evaluated.
  """
  networks = make_ppo_networks(observation_size, action_size, ppo)
  template = {"params": networks.init(jax.random.PRNGKey(0)),
              "normaliser": init_normalizer(observation_size)}
  restored = ckpt_lib.restore_latest_fields(run_dir, template)
  if restored is None:
    raise FileNotFoundError(f"{run_dir}: no checkpoint to evaluate")
  return restored


def _eval_env(cfg, library, split: str, where: str, physics_sets=()):
  """(evaluation env, whole library): the env plays the split's clips of the
  run's motions (or `library`) with the run's objects, episodes as long as
  the longest clip; the training env's template needs the whole library.
  `physics_sets`: `key=value` overrides of the run's `PhysicsOptions`
  (e.g. "mjx_impl=warp"); ValueError naming a bad one."""
  lib = library if library is not None else uhc_run.load_motions(cfg.motions)
  idx = lib.indices(split)
  if idx.size == 0:
    raise ValueError(f"{where}: the motion library has no '{split}' clips")
  clips = lib.subset(idx)
  env_cfg = uhc_run.make_env_config(cfg.env)
  # The clips' objects join the run's: a controller trained without the
  # platform is still judged on a step clip with its platform.
  need = objs.names_of_classes(clips.obj_class)
  env_cfg = dataclasses.replace(
      env_cfg, max_episode_steps=lib.max_len + 1,
      objects=env_cfg.objects + tuple(n for n in need
                                      if n not in env_cfg.objects))
  if physics_sets:
    try:
      env_cfg = dataclasses.replace(env_cfg, physics=(
          config_json.replace_from_strings(env_cfg.physics, physics_sets)))
    except ValueError as e:
      raise ValueError(f"{where}: physics override: {e}") from e
  return ImitationEnv(clips, env_cfg), lib


def _load_shipped(path: str, library, split: str,
                  physics_sets=()) -> Policy:
  """A controller saved by `egokin.policies.uhc.save_uhc` (e.g. assets/uhc),
  on the motions of the run it was exported from (or `library`)."""
  import json  # pylint: disable=import-outside-toplevel
  from egokin.policies import uhc as uhc_lib  # pylint: disable=import-outside-toplevel
  from egokin.train.normalize import normalize  # pylint: disable=import-outside-toplevel
  uhc = uhc_lib.load_uhc(path)
  prov = json.loads(uhc.provenance.get("provenance", "{}"))
  if "run" not in prov and library is None:
    raise ValueError(f"{path}/uhc.json: key 'info.provenance' names no run "
                     "config; pass the motion library (--motions)")
  cfg = uhc_run.load_run_config(None)
  if "run" in prov:
    run = prov["run"]
    cfg = uhc_run.RunConfig(motions=run["motions"], env=run["env"],
                            ppo=cfg.ppo.from_dict(run["ppo"]))
  env, _ = _eval_env(cfg, library, split, path, physics_sets)

  def act(obs):
    if uhc.normalize_observations:
      obs = normalize(uhc.normaliser, obs, uhc.obs_clip)
    return uhc.module.apply(uhc.params, obs)
  return Policy(env=env, act=jax.jit(act),
                iteration=int(prov.get("iteration", -1)))


def load_policy(run_dir: str, library=None, split: str = "test",
                physics_sets=()) -> Policy:
  """Restores the newest checkpoint of a `egokin train uhc` run directory,
  or a shipped controller directory (uhc.json + uhc.npz). `physics_sets`
  overrides the simulator settings of the evaluation env (`key=value` of
  `PhysicsOptions`, e.g. "mjx_impl=warp" to play the MJX backend on MuJoCo
  Warp)."""
  if not os.path.isfile(os.path.join(run_dir, "run.json")) and \
      os.path.isfile(os.path.join(run_dir, "uhc.json")):
    return _load_shipped(run_dir, library, split, physics_sets)
  cfg = run_config(run_dir)
  env, _ = _eval_env(cfg, library, split, run_dir, physics_sets)
  fields, step = restore_networks(run_dir, env.observation_size,
                                  env.action_size, cfg.ppo)
  networks = make_ppo_networks(env.observation_size, env.action_size, cfg.ppo)
  apply = make_policy_apply(networks, cfg.ppo, deterministic=True)
  params = (fields["params"], fields["normaliser"])
  act = jax.jit(lambda obs: apply(params, obs, jax.random.PRNGKey(0))[0])
  return Policy(env=env, act=act, iteration=int(step))


def _rollout_mjx(policy: Policy, n_steps: int):
  env = policy.env
  n = env.library.num_clips
  physics.check_env_batch(env, n)
  state = jax.vmap(env.reset_to)(jnp.arange(n), jnp.zeros(n, jnp.int32))

  def step(carry, _):
    s, alive = carry
    s2 = jax.vmap(env.step)(s, policy.act(s.obs))
    fail = alive & (s2.metrics["fell"] > 0)
    alive2 = alive & (s2.done == 0)
    return (s2, alive2), (s2.data.qpos[:, :C.NQ], alive2, fail)

  run = jax.jit(lambda s: jax.lax.scan(
      step, (s, jnp.ones(n, bool)), None, length=n_steps)[1])
  qpos, alive, fail = (np.asarray(x) for x in run(state))
  return qpos.swapaxes(0, 1), alive.T, fail.T  # (N, T, ...)


def _rollout_mujoco(policy: Policy, clip: int, n_steps: int, fns=None):
  """One clip on C MuJoCo; `fns`: `_host_fns(policy.env)`, made once for
  all the clips of an evaluation (made here when None)."""
  env = policy.env
  m = env.scene.model
  d = mujoco.MjData(m)
  reset, obs_fn, ctrl_fn = _host_fns(env) if fns is None else fns
  s0 = reset(clip, 0)
  d.qpos[:] = np.asarray(s0.data.qpos)
  d.qvel[:] = np.asarray(s0.data.qvel)
  d.mocap_pos[:] = np.asarray(s0.data.mocap_pos)
  d.mocap_quat[:] = np.asarray(s0.data.mocap_quat)
  mujoco.mj_forward(m, d)
  qpos, alive, fail = [], [], []
  ok = True
  for t in range(n_steps):
    obs = obs_fn(d.qpos[:C.NQ], d.qvel[:C.NV], clip, t)
    ctrl, wrench = ctrl_fn(policy.act(obs[None])[0], clip, t)
    physics.mujoco_policy_step(m, d, np.asarray(ctrl, np.float64),
                               np.asarray(wrench, np.float64),
                               root_body=int(env.scene.ids.pelvis),
                               n_substeps=env.cfg.physics.n_substeps)
    frame = min(t + 1, int(env.library.lengths[clip]) - 1)
    err = float(np.mean(np.linalg.norm(
        _fk(d.qpos[:C.NQ]) - np.asarray(env.library.body_pos[clip, frame]),
        axis=-1)))
    fell = ok and (err > env.cfg.fall_distance
                   or physics.diverged_np(d.qpos, d.qvel))
    ok = ok and not fell and frame < int(env.library.lengths[clip]) - 1
    qpos.append(d.qpos[:C.NQ].copy())
    alive.append(ok)
    fail.append(fell)
  return np.stack(qpos), np.array(alive), np.array(fail)


_FK = jax.jit(lambda q: kinematics.forward_kinematics(q)[0])


def _fk(qpos: np.ndarray) -> np.ndarray:
  return np.asarray(_FK(jnp.asarray(qpos, jnp.float32)))


def _fk_padded(qpos: np.ndarray, rows: int) -> np.ndarray:
  """`_fk` of (T, 76) poses padded (last pose repeated) to `rows`, so that
  the clips of an evaluation share one compilation; (T, 24, 3)."""
  n = qpos.shape[0]
  pad = np.concatenate([qpos, np.repeat(qpos[-1:], max(rows - n, 0), 0)])
  return _fk(pad)[:n]


def _host_fns(env: ImitationEnv):
  """(reset, observation, controls) of an env, jitted: made once per
  evaluation (a jit made per clip would compile per clip)."""
  reset = jax.jit(env.reset_to)
  obs = jax.jit(lambda q, v, c, f: env._observe_state(
      jnp.asarray(q, jnp.float32), jnp.asarray(v, jnp.float32), c, f))
  ctrl = jax.jit(env._ctrl_and_wrench)
  return reset, obs, ctrl


def evaluate(policy: Policy, backend: str = "mjx") -> dict:
  """Per-class and overall metrics (see the module docstring)."""
  env, lib = policy.env, policy.env.library
  lengths = np.asarray(lib.lengths)
  n_steps = int(lengths.max()) - 1
  if backend == "mjx":
    qpos, alive, fail = _rollout_mjx(policy, n_steps)
  elif backend == "mujoco":
    fns = _host_fns(env)
    runs = [_rollout_mujoco(policy, c, int(lengths[c]) - 1, fns)
            for c in range(lib.num_clips)]
  else:
    raise ValueError(f"backend must be 'mjx' or 'mujoco', got {backend!r}")
  per_clip = []
  for c in range(lib.num_clips):
    if backend == "mjx":
      q, a, f = qpos[c], alive[c], fail[c]
    else:
      q, a, f = runs[c]
    n = int(lengths[c]) - 1
    q, f = q[:n], f[:n]
    played = int(np.argmax(f)) if f.any() else n  # frames before a fall
    sim = kinematics.to_smpl_order(_fk_padded(q[:max(played, 3)], n_steps))
    ref = kinematics.to_smpl_order(np.asarray(lib.body_pos[c, 1:1 + sim.shape[0]]))
    per_clip.append({
        "clip": lib.names[c], "action": ACTIONS[int(lib.action_id[c])],
        "success": not bool(f.any()), "frames": played,
        "mpjpe": float(metrics.mpjpe(sim, ref)),
        "global_mpjpe": float(metrics.global_mpjpe(sim, ref)),
        "accel_error": float(metrics.accel_error(sim, ref))})
  return {"backend": backend, "iteration": policy.iteration,
          "objects": list(env.scene.objects),
          "physics": dataclasses.asdict(env.cfg.physics),
          "summary": summarize(per_clip), "clips": per_clip}


def summarize(per_clip: list[dict]) -> dict:
  groups = {"all": per_clip}
  for r in per_clip:
    groups.setdefault(r["action"], []).append(r)
  out = {}
  for name, rows in groups.items():
    out[name] = {"clips": len(rows),
                 "success_rate": float(np.mean([r["success"] for r in rows]))}
    for k in ("mpjpe", "global_mpjpe", "accel_error"):
      out[name][k] = float(np.mean([r[k] for r in rows]))
  return out
