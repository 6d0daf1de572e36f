"""EgoPose: PPO training on the EgoPose env, and test-time prediction.

A run config (`EgoPoseRunConfig`, JSON, saved as RUN/run.json) has four
sections:

    {"data": {"dataset": DIR, "posereg": RUN, "context": "posereg"},
     "env": {...EgoPoseConfig...}, "ppo": {...PPOConfig...},
     "failsafe": {...FailSafeConfig...}}

`--set section.key=value` overrides any field (`egokin.config_json`).

Data. The env imitates the dataset's training takes (ground-truth qpos and
bodies, objects at their true poses). The policy's video context is, per
take and frame, `data.context`:

* "posereg" (default): the BiLSTM outputs (2 x 128) of the PoseReg run
  `data.posereg` over the take's image features: EgoPose's LSTM over the
  image features, trained with the supervised pose loss and frozen during
  PPO (EgoPose trains its video LSTM with the policy; a frozen one keeps our
  feed-forward PPO unchanged and starts RL from an informative context);
* "features": the raw features phi_t (512), no recurrence (an ablation).

PoseReg is needed anyway: its prediction is the kinematic estimate of the
test-time fail-safe.

Training is `egokin.train.loop.train` (our jitted PPO: checkpoints, resume,
tqdm / TensorBoard / metrics.jsonl) with the policy and value MLPs [300, 200]
(ReLU) of `egokin.policies.networks`. RUN/egopose.json keeps what test time
needs besides the checkpoint (observation size, action offset).

Prediction (`predict_egopose`) runs on C MuJoCo (CPU), one take: the
humanoid starts in PoseReg's first frame (its root anchored on the first
camera pose), the policy's mean action drives it, and the fail-safe
(`egokin.policies.egopose.failsafe_step`) resets it to PoseReg's estimate
of the frame (aligned to where the humanoid stands) when it loses balance.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import orbax.checkpoint as ocp

from egokin import config_json, physics
from egokin import dataset as dataset_lib
from egokin import io as eio
from egokin.envs.egopose import EgoPoseConfig, EgoPoseEnv, egopose_observation
from egokin.model import build_scene
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.model.scene import Scene
from egokin.motion import library as library_lib
from egokin.motion import synth
from egokin.motion.clip import ACTIONS, MotionClip
from egokin.motion.synth import actions
from egokin.policies import egopose as policy_lib
from egokin.policies.networks import (load_named_npz, make_ppo_networks,
                                      named_leaves)
from egokin.train import checkpoint as ckpt_lib
from egokin.train import posereg as posereg_lib
from egokin.train.config import PPOConfig
from egokin.train.normalize import RunningStats

RUN_FILE = "run.json"
INFO_FILE = "egopose.json"
EXPORT_FILE = "egopose.npz"  # export_egopose: weights, no optimiser state
EXPORT_META = "export.json"
CONTEXTS = ("posereg", "features")


@dataclasses.dataclass(frozen=True)
class EgoPoseData:
  """Where the takes, features and the PoseReg run come from."""

  dataset: str = ""  # dataset directory with features (train split)
  posereg: str = ""  # PoseReg run: context and fail-safe estimate
  context: str = "posereg"  # "posereg" (BiLSTM) | "features" (raw phi_t)

  def __post_init__(self):
    if self.context not in CONTEXTS:
      raise ValueError(f"EgoPoseData.context must be one of {CONTEXTS}, got "
                       f"{self.context!r}")


@dataclasses.dataclass(frozen=True)
class EgoPoseRunConfig:
  """A whole EgoPose run (see the module docstring)."""

  data: EgoPoseData = EgoPoseData()
  env: EgoPoseConfig = EgoPoseConfig()
  ppo: PPOConfig = PPOConfig(policy_hidden_sizes=(300, 200),
                             value_hidden_sizes=(300, 200), activation="relu")
  failsafe: policy_lib.FailSafeConfig = policy_lib.FailSafeConfig()

  def to_dict(self) -> dict[str, Any]:
    return config_json.to_dict(self)


def _merged(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict:
  """`base` with `update` written over it, nested dicts merged."""
  out = dict(base)
  for k, v in update.items():
    nested = isinstance(v, Mapping) and isinstance(out.get(k), Mapping)
    out[k] = _merged(out[k], v) if nested else v
  return out


def load_run_config(path: str | None, overrides: Sequence[str] = ()
                    ) -> EgoPoseRunConfig:
  """A run config from JSON (or the defaults) with `section.key=value`.

  The file is read over `EgoPoseRunConfig()`, so a section that sets a few
  fields keeps EgoPose's other defaults (e.g. "ppo" keeps the [300, 200]
  ReLU networks, not `PPOConfig`'s own defaults); unknown keys are refused.
  """
  cfg = EgoPoseRunConfig()
  if path is not None:
    raw = _read_json(path)
    if not isinstance(raw, Mapping):
      raise eio.FileFormatError(f"{path}: expected a JSON object with "
                                "sections data, env, ppo, failsafe")
    cfg = config_json.from_dict(EgoPoseRunConfig,
                                _merged(config_json.to_dict(cfg), raw), path)
  return config_json.replace_from_strings(cfg, overrides)


# ----------------------------------------------------------------------------
# Data: takes -> motion library and context.


def object_name(obj_class: int) -> str | None:
  """The object of a class id (None for -1 / none)."""
  for name, info in objs.OBJECTS.items():
    if info.class_id == obj_class:
      return name
  return None


def clip_from_take(name: str, take: Mapping[str, Any]) -> MotionClip:
  """A MotionClip of a take in the authors' layout.

  Body positions / orientations are the take's `wbpos` / `wbquat` when
  present (egokin datasets), else the synthesizer's numpy forward
  kinematics (no compile per length). The object is the take's class at
  its true pose (`obj_pose_gt`, else `obj_pose`).
  """
  qpos = np.asarray(take["qpos"], np.float32)
  n = qpos.shape[0]
  one_hot = np.asarray(take["action_one_hot"])
  action = ACTIONS[int(np.argmax(one_hot[0]))] if one_hot[0].any() else "none"
  obj = object_name(int(take.get("obj_class", -1)))
  obj_pose = None
  if obj is not None:
    pose = take["obj_pose_gt"] if "obj_pose_gt" in take else take["obj_pose"]
    obj_pose = np.asarray(pose, np.float32)[:, None, :7]
  if "wbpos" in take and "wbquat" in take:
    pos = np.asarray(take["wbpos"], np.float32).reshape(n, C.NUM_BODIES, 3)
    quat = np.asarray(take["wbquat"], np.float32).reshape(n, C.NUM_BODIES, 4)
    return MotionClip(
        name=name, qpos=qpos, qvel=np.asarray(take["qvel"], np.float32),
        body_pos=pos, body_quat=quat,
        head_pose=np.concatenate([pos[:, C.HEAD_ID], quat[:, C.HEAD_ID]], -1),
        action=action, obj_names=() if obj is None else (obj,),
        obj_pose=obj_pose)
  kind = next(k for k, a in actions.ACTION_OF.items() if a == action)
  return synth.to_clip(name, actions.Motion(
      kind, qpos, () if obj is None else (obj,), obj_pose))


def pad_context(per_take: Sequence[np.ndarray], max_len: int) -> np.ndarray:
  """(N, max_len, C): each take's (T, C) padded by its last row (as the
  motion library pads its clips)."""
  return np.stack([np.concatenate([c, np.repeat(c[-1:], max_len - len(c), 0)])
                   for c in per_take]).astype(np.float32)


def take_context(data: EgoPoseData, features: np.ndarray,
                 posereg=None) -> np.ndarray:
  """(T, C) video context of one take's features (see `EgoPoseData`)."""
  if data.context == "features":
    return np.asarray(features, np.float32)
  params, cfg = posereg
  return posereg_lib.posereg_context(params, cfg, features)


def load_posereg_run(data: EgoPoseData):
  """(params, config) of `data.posereg`, with a clear error when unset."""
  if not data.posereg:
    raise ValueError("data.posereg: no PoseReg run given (needed for the "
                     "fail-safe and the 'posereg' context); train one with "
                     "`egokin train posereg` and set data.posereg=RUN")
  return posereg_lib.load_posereg(data.posereg)


def make_env(cfg: EgoPoseRunConfig, names: Sequence[str] | None = None,
             action_offset=None) -> EgoPoseEnv:
  """The EgoPose env over the dataset's training takes (or `names`)."""
  if not cfg.data.dataset:
    raise ValueError("data.dataset: no dataset directory given")
  ds, _ = dataset_lib.load_dataset(cfg.data.dataset)
  if names is None:
    names = ds.train or tuple(ds.takes)
  takes = posereg_lib.takes_from_dataset(ds, names, cfg.data.dataset)
  lib = library_lib.from_clips([clip_from_take(n, ds.takes[n]) for n in names],
                               split=("train",) * len(names))
  posereg = (load_posereg_run(cfg.data) if cfg.data.context == "posereg"
             else None)
  context = pad_context([take_context(cfg.data, t.features, posereg)
                         for t in takes], lib.max_len)
  return EgoPoseEnv(lib, context, cfg.env, action_offset=action_offset)


# ----------------------------------------------------------------------------
# Training.


def run(cfg: EgoPoseRunConfig, out_dir: str, resume=None):
  """Trains EgoPose; see `egokin.train.loop.train` for `resume` and the
  return value. Writes RUN/run.json and RUN/egopose.json first."""
  from egokin.train.loop import train  # pylint: disable=import-outside-toplevel
  load_posereg_run(cfg.data)  # fail early: the fail-safe needs it
  env = make_env(cfg)
  os.makedirs(out_dir, exist_ok=True)
  config_json.save_json(os.path.join(out_dir, RUN_FILE), cfg)
  eio.atomic_write_json(os.path.join(out_dir, INFO_FILE), {
      "observation_size": env.observation_size,
      "action_size": env.action_size, "context_size": env.context_size,
      "action_offset": np.asarray(env.action_offset).tolist(),
      "train_takes": list(env.library.names)})
  return train(env, cfg.ppo, out_dir, resume=resume)


# ----------------------------------------------------------------------------
# Test time.


@dataclasses.dataclass(frozen=True)
class EgoPoseModel:
  """What `predict_egopose` needs of a run."""

  config: EgoPoseRunConfig
  policy: policy_lib.EgoPosePolicy
  action_offset: np.ndarray  # (69,)
  posereg: tuple  # (params, PoseRegConfig)
  iteration: int
  run_dir: str
  info: Mapping[str, Any]  # RUN/egopose.json
  scene: Scene  # the training scene (config.env objects and physics)


def _read_json(path: str) -> Any:
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no such file")
  try:
    with open(path, encoding="utf-8") as f:
      return json.load(f)
  except json.JSONDecodeError as e:
    raise eio.FileFormatError(f"{path}: not valid JSON ({e})") from e


def restore_params(run_dir: str) -> tuple[Any, RunningStats, int]:
  """(PPO params, observation normaliser, iteration) of a run's newest
  checkpoint, read without rebuilding the training env."""
  ckpt = ckpt_lib.Checkpointer(run_dir, max_to_keep=None, read_only=True)
  try:
    step = ckpt.latest_step()
    if step is None:
      raise FileNotFoundError(f"{run_dir}: no checkpoint (ckpt_<i>/)")
    raw = ckpt._manager.restore(  # pylint: disable=protected-access
        step, args=ocp.args.Composite(state=ocp.args.StandardRestore(
            ckpt_lib.saved_abstract(ckpt.item_dir(step)))))
  finally:
    ckpt.close()
  state = raw.state
  norm = state["normaliser"]
  return (jax.tree.map(jnp.asarray, state["params"]),
          RunningStats(count=jnp.asarray(norm["count"]),
                       mean=jnp.asarray(norm["mean"]),
                       m2=jnp.asarray(norm["m2"])), int(step))


def _networks_template(info: Mapping[str, Any], cfg: EgoPoseRunConfig):
  """Shape structs of {"params": PPO params, "normaliser": stats} of a run
  with `info` (RUN/egopose.json)."""
  obs, act = int(info["observation_size"]), int(info["action_size"])
  nets = make_ppo_networks(obs, act, cfg.ppo)
  vec = lambda *s: jax.ShapeDtypeStruct(s, jnp.float32)  # noqa: E731
  return {"params": jax.eval_shape(nets.init, jax.random.PRNGKey(0)),
          "normaliser": {"count": vec(), "mean": vec(obs), "m2": vec(obs)}}


def _load_export(export_dir: str, info: Mapping[str, Any],
                 cfg: EgoPoseRunConfig) -> tuple[Any, RunningStats, int]:
  """(PPO params, normaliser, iteration) of an `export_egopose` folder."""
  npz = os.path.join(export_dir, EXPORT_FILE)
  tree = load_named_npz(npz, _networks_template(info, cfg),
                        f"the EgoPose networks of {INFO_FILE} and {RUN_FILE}")
  meta = _read_json(os.path.join(export_dir, EXPORT_META))
  norm = tree["normaliser"]
  return (tree["params"], RunningStats(count=norm["count"], mean=norm["mean"],
                                       m2=norm["m2"]), int(meta["step"]))


def _posereg_path(run_dir: str, cfg: EgoPoseRunConfig) -> EgoPoseRunConfig:
  """An exported run's relative data.posereg is relative to its folder."""
  path = cfg.data.posereg
  if not path or os.path.isabs(path):
    return cfg
  return dataclasses.replace(cfg, data=dataclasses.replace(
      cfg.data, posereg=os.path.normpath(os.path.join(run_dir, path))))


def is_export(path: str) -> bool:
  """Whether `path` is an `export_egopose` folder (not a training run)."""
  return os.path.isfile(os.path.join(path, EXPORT_FILE))


def load_egopose(run_dir: str) -> EgoPoseModel:
  """A trained EgoPose run, or a folder written by `export_egopose`, with
  its PoseReg (run.json's data.posereg; in an export, relative to it)."""
  cfg = load_run_config(os.path.join(run_dir, RUN_FILE))
  info = _read_json(os.path.join(run_dir, INFO_FILE))
  if is_export(run_dir):
    cfg = _posereg_path(run_dir, cfg)
    params, normaliser, step = _load_export(run_dir, info, cfg)
  else:
    params, normaliser, step = restore_params(run_dir)
  policy = policy_lib.make_policy(params, normaliser,
                                  int(info["observation_size"]),
                                  int(info["action_size"]), cfg.ppo)
  return EgoPoseModel(
      cfg, policy, np.asarray(info["action_offset"], np.float32),
      load_posereg_run(cfg.data), step, run_dir, info,
      build_scene(cfg.env.objects, options=cfg.env.physics))


def export_egopose(run_dir: str, out_dir: str) -> dict:
  """Writes an EgoPose run's newest policy, value and observation
  normaliser without the optimiser state: OUT/egopose.npz (one array per
  parameter, named by its path), OUT/run.json (the run's config, its
  data.posereg made relative to OUT so the folder and its PoseReg move
  together, e.g. assets/egopose and assets/posereg), OUT/egopose.json
  (sizes, action offset, train takes) and OUT/export.json (source run,
  iteration, the PoseReg's absolute path at export time). `load_egopose(OUT)`
  and the report's "egopose" method read it. Returns export.json's
  contents."""
  cfg = load_run_config(os.path.join(run_dir, RUN_FILE))
  info = _read_json(os.path.join(run_dir, INFO_FILE))
  params, normaliser, step = restore_params(run_dir)
  load_posereg_run(cfg.data)  # the export is useless without its PoseReg
  os.makedirs(out_dir, exist_ok=True)
  tree = {"params": jax.device_get(params),
          "normaliser": {"count": normaliser.count, "mean": normaliser.mean,
                         "m2": normaliser.m2}}
  eio.atomic_save_npz(os.path.join(out_dir, EXPORT_FILE), **{
      k: np.asarray(v, np.float32) for k, v in named_leaves(tree).items()})
  rel = os.path.relpath(os.path.abspath(cfg.data.posereg),
                        os.path.abspath(out_dir))
  config_json.save_json(os.path.join(out_dir, RUN_FILE), dataclasses.replace(
      cfg, data=dataclasses.replace(cfg.data, posereg=rel)))
  eio.atomic_write_json(os.path.join(out_dir, INFO_FILE), info)
  meta = {"format": 1, "stage": "egopose", "run": os.path.abspath(run_dir),
          "step": step, "posereg": os.path.abspath(cfg.data.posereg)}
  eio.atomic_write_json(os.path.join(out_dir, EXPORT_META), meta)
  return meta


def _test_env(model: EgoPoseModel, kin_qpos: np.ndarray, obj_class: int,
              obj_pose: np.ndarray | None) -> EgoPoseEnv:
  """A one-clip env on the model's scene whose "clip" is the first two
  frames of the kinematic estimate: it places the objects (at their
  estimated first pose) for the start state. Two frames whatever the take,
  so its (eager) operations compile once."""
  obj = object_name(obj_class)
  clip = synth.to_clip("take", actions.Motion(
      "walk", kin_qpos[[0, min(1, len(kin_qpos) - 1)]],
      () if obj is None else (obj,),
      None if obj is None else np.repeat(obj_pose[:1, None, :7], 2, 0)))
  lib = library_lib.from_clips([clip], split=("test",))
  context = np.zeros((1, 2, int(model.info["context_size"])), np.float32)
  return EgoPoseEnv(lib, context, model.config.env,
                    action_offset=model.action_offset,
                    scene=_take_scene(model, obj))


def _take_scene(model: EgoPoseModel, obj: str | None) -> Scene:
  """The training scene, with the take's object added when the training
  scene lacks it (a walk + sit policy still meets the platform of a step
  take; the policy's observation holds no object)."""
  if obj is None or obj in model.scene.objects:
    return model.scene
  return _scene_with(tuple(model.scene.objects) + (obj,),
                     model.config.env.physics)


@functools.lru_cache(maxsize=8)
def _scene_with(objects: tuple[str, ...], physics_options) -> Scene:
  return build_scene(objects, options=physics_options)


_observe = jax.jit(egopose_observation)


def _object_pose_fn(env: EgoPoseEnv, obj_class: int):
  """d -> (7,) pose of the take's object in MjData `d` (None: no object):
  the push box's free joint, else the static object's mocap pose."""
  name = object_name(obj_class)
  if name is None or name not in env.scene.objects:
    return None
  if name == "box":
    a = int(env.scene.ids.box_qpos_adr)
    return lambda d: d.qpos[a:a + 7].copy()
  mid = int(env.scene.ids.object_mocap[name])
  return lambda d: np.concatenate([d.mocap_pos[mid], d.mocap_quat[mid]])


def _mujoco_rollout(model: EgoPoseModel, env: EgoPoseEnv,
                    kin_qpos: np.ndarray, kin_qvel: np.ndarray,
                    context: np.ndarray, obj_class: int = -1
                    ) -> dict[str, Any]:
  """One take on C MuJoCo: {"qpos" (T, 76), "reset_frames", "values"
  (T - 1,), "obj_pose" (T, 7) or None}."""
  m = env.scene.model
  d = mujoco.MjData(m)
  s0 = env.reset_to(0, 0)
  for f in ("qpos", "qvel", "mocap_pos", "mocap_quat"):
    getattr(d, f)[:] = np.asarray(getattr(s0.data, f))
  mujoco.mj_forward(m, d)
  last = len(context) - 1

  def observe(t):  # the context of the frame the action aims at
    return _observe(d.qpos[:C.NQ].astype(np.float32),
                    d.qvel[:C.NV].astype(np.float32),
                    context[min(t + 1, last)])

  head = int(env.scene.ids.body[C.HEAD_ID])
  fs, fs_cfg = policy_lib.FailSafeState(), model.config.failsafe
  n = kin_qpos.shape[0]
  obj_fn = _object_pose_fn(env, obj_class)
  qpos, resets, values = [d.qpos[:C.NQ].copy()], [], []
  obj = [] if obj_fn is None else [obj_fn(d)]
  for t in range(n - 1):
    obs = observe(t)
    value = float(model.policy.value(obs))
    fs, reset = policy_lib.failsafe_step(fs, value, float(d.xpos[head, 2]),
                                         fs_cfg)
    if reset and t > 0:
      q, v = policy_lib.align_to(kin_qpos[t], kin_qvel[t], d.qpos[:C.NQ])
      d.qpos[:C.NQ], d.qvel[:C.NV] = q, v
      mujoco.mj_forward(m, d)
      resets.append(t)
      obs = observe(t)
    values.append(value)
    action = np.asarray(model.policy.act(obs), np.float64)
    physics.mujoco_policy_step(
        m, d, model.action_offset.astype(np.float64) + action, np.zeros(6),
        root_body=int(env.scene.ids.pelvis),
        n_substeps=env.cfg.physics.n_substeps)
    qpos.append(d.qpos[:C.NQ].copy())
    if obj_fn is not None:
      obj.append(obj_fn(d))
  return {"qpos": np.stack(qpos), "reset_frames": resets,
          "values": np.asarray(values),
          "obj_pose": np.stack(obj) if obj else None}


def predict_egopose(run_dir: str | EgoPoseModel,
                    take: Mapping[str, Any]) -> dict[str, Any]:
  """EgoPose's estimate of one take, simulated on C MuJoCo.

  Args:
    run_dir: an `egokin train egopose` run directory (or a loaded model).
    take: {"features": (T, 512), "cam_pose": (T, 7), optional "obj_class"
      (int, -1 none) and "obj_pose" (T, 7) estimated object pose (the scene
      places the object at its first pose)}: the inputs only.

  Returns:
    {"qpos": (T, 76) simulated motion, "resets": number of fail-safe resets,
     "reset_frames": [t, ...], "kinematic_qpos": (T, 76) PoseReg's estimate,
     "values": (T - 1,) the value at each step, "obj_pose": (T, 7) the
     object's simulated pose (None without an object)}.
  """
  model = run_dir if isinstance(run_dir, EgoPoseModel) else load_egopose(
      run_dir)
  for key in ("features", "cam_pose"):
    if key not in take:
      raise ValueError(f"take: missing key {key!r} (expected 'features' "
                       "(T, 512) and 'cam_pose' (T, 7))")
  features = np.asarray(take["features"], np.float32)
  params, pcfg = model.posereg
  kin_qpos = posereg_lib.predict_posereg(
      params, pcfg, {"features": features, "cam_pose": take["cam_pose"]})
  kin_qvel = synth.compute_qvel(kin_qpos)
  context = take_context(model.config.data, features, model.posereg)
  obj_class = int(take.get("obj_class", -1))
  obj_pose = take.get("obj_pose")
  if obj_class >= 0 and obj_pose is None:
    raise ValueError(f"take: obj_class {obj_class} but no 'obj_pose' (T, 7) "
                     "(the estimated object pose places the object)")
  env = _test_env(model, kin_qpos, obj_class,
                  None if obj_pose is None else np.asarray(obj_pose))
  out = _mujoco_rollout(model, env, kin_qpos, kin_qvel, context, obj_class)
  return {**out, "resets": len(out["reset_frames"]),
          "kinematic_qpos": kin_qpos}
