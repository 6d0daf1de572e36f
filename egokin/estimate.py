"""Test-time estimation: the kinematic policy's mean action, closed loop with
the frozen UHC in simulation (the paper's inference, section 3.3).

For a take's observations (image features phi_t, camera track h_t, object
pose o_t, action one-hot; `egokin.policies.agent_centric`'s inputs, (T, ...)):

    q_0, qd_0 = pi_init(context)                    first state (Alg. 2, l. 7-8)
    for t in 0 .. T-2:
      c_t = T_AC(q_t, inputs of frame t+1)          from the SIMULATED q_t
      a_t = mean of pi_step(h_t, c_t)
      q~_{t+1} = T_finite(q_t, a_t)                 kinematic target
      PD targets, root wrench = UHC(q_t, qd_t, q~_{t+1})
      q_{t+1} = 15 physics steps at 450 Hz

Two backends with the same jitted policy functions:
* `estimate_take(models, inputs)`: one take on C MuJoCo (CPU); it also
  returns the controls it applied, which `replay` re-simulates without the
  policy (the bare physics of the same frames).
* `make_batch_estimator(env, models, T)`: many takes at once on MJX
  (`DynaEnv.reset_to` + `lax.scan` of vmapped steps).
Both return the simulated poses q_{0:T} and the kinematic targets;
`estimate_take` the object trajectory too. `estimate_video` runs the whole
chain from a video file (flow -> features -> inputs -> estimation).

Falls. The loop has no reset (the paper's inference), so a humanoid that
loses balance lies on the floor for the rest of the take. Both backends say
so without the ground truth: `fell` is True and `fall_frame` the first frame
where the simulated head is below `FALL_HEAD_HEIGHT` (0.5 m; a seated
wearer's head is about 1 m up, a fallen one's under 0.4 m). The evaluation
counts a fall as a failed interaction (S_inter, FACTS "Metrics"). A C MuJoCo
simulation that diverges (`physics.diverged_np`: a non-finite state, or a
velocity above `physics.MAX_ABS_QVEL`, the rule of the MJX envs) is a fall
too: `estimate_take` stops there, holds the last sound frame and says where
("diverged"), so a
report counts the take as failed instead of losing it.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from egokin import physics
from egokin import rotations as rot
from egokin.model import build_scene
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.policies import agent_centric as ac
from egokin.policies import fast
from egokin.policies.uhc import DEFAULT_DIR as DEFAULT_UHC
from egokin.policies.uhc import UHC, load_uhc, uhc_controls

ASSETS = os.path.join(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))), "assets")
DEFAULT_KINPOLY = os.path.join(ASSETS, "kinpoly", "dyna")
FALLBACK_KINPOLY = os.path.join(ASSETS, "kinpoly", "sl")
FALL_HEAD_HEIGHT = 0.5  # m: a simulated head lower than this has fallen


def first_fall(head_height: np.ndarray,
               threshold: float = FALL_HEAD_HEIGHT) -> int | None:
  """The first frame whose head height (T,) is below `threshold` or not
  finite (a diverged simulation), or None."""
  h = np.asarray(head_height)
  low = np.flatnonzero(~(h >= threshold))
  return int(low[0]) if low.size else None


def fall_frame(head_height: np.ndarray,
               diverged: int | None = None) -> int | None:
  """A simulated take's fall, the one rule of every simulated report row:
  the earlier of `first_fall(head_height)` and the frame the simulation
  diverged (`diverged`, None if it did not), or None."""
  frames = [f for f in (first_fall(head_height), diverged) if f is not None]
  return min(frames) if frames else None


@dataclasses.dataclass(frozen=True)
class Models:
  """What estimation needs: kinematic policy, its params, the UHC."""

  policy: Any  # egokin.policies.kinematic.KinematicPolicy
  params: Any
  uhc: UHC
  source: dict  # where each came from (for reports)

  @property
  def kin_cfg(self):
    return self.policy.cfg


def load_models(kinpoly: str | None = None, uhc: str | None = None,
                controller: UHC | None = None) -> Models:
  """Loads a kinematic-policy run (Alg. 2 `dyna` run, or an Alg. 1 `sl`
  run; default the shipped assets/kinpoly/dyna, else assets/kinpoly/sl) and
  a UHC (default assets/uhc). `controller`: the UHC already loaded from
  `uhc` (which then only names it in `source`)."""
  from egokin.train import kinpoly_sl  # pylint: disable=import-outside-toplevel
  if kinpoly is None:
    kinpoly = DEFAULT_KINPOLY if os.path.isdir(DEFAULT_KINPOLY) \
        else FALLBACK_KINPOLY
  if not os.path.isdir(kinpoly):
    raise FileNotFoundError(f"{kinpoly}: no kinematic-policy run (train one "
                            "with `egokin train kinpoly`)")
  stage = kinpoly_sl.run_stage(kinpoly)
  policy, params, _ = kinpoly_sl.load_policy(kinpoly)
  uhc = uhc or DEFAULT_UHC
  if controller is None:
    controller = load_uhc(uhc)
  return Models(policy=policy, params=params, uhc=controller,
                source={"kinpoly": os.path.abspath(kinpoly), "stage": stage,
                        "uhc": os.path.abspath(uhc)})


def _step_fn(models: Models):
  """Jitted (packed, carry, gh, qv, inputs, t) -> (carry, out): one frame of
  the closed loop (gh: `fast.recurrent_terms` of carry), compiled once per
  policy and UHC settings (cached)."""
  u = models.uhc
  return _jitted_step(models.policy, (u.normalize_observations, u.obs_clip,
                                      u.activation, u.residual_force_scale,
                                      u.residual_force_limit, u.hidden_sizes))


_PACKED: dict[int, tuple[Models, Any]] = {}


def _packed(models: Models):
  """The transposed weights of `egokin.policies.fast` (cached per Models)."""
  hit = _PACKED.get(id(models))
  if hit is None or hit[0] is not models:
    if len(_PACKED) > 8:
      _PACKED.clear()
    hit = (models, (fast.pack_step(models.params, models.kin_cfg),
                    fast.pack_uhc(models.uhc), models.uhc))
    _PACKED[id(models)] = hit
  return hit[1]


FEATURE_TERMS = "feature_terms"
_feature_terms = jax.jit(fast.feature_terms)
_recurrent_terms = jax.jit(fast.recurrent_terms)


def padded_length(n: int, minimum: int = 64) -> int:
  """The per-frame call's input length for a take of n frames: the next
  power of two >= n (at least `minimum`), so takes of similar lengths share
  one compilation instead of compiling one per length."""
  return max(minimum, 1 << max(int(n) - 1, 0).bit_length())


def device_inputs(models: Models, inputs: Mapping[str, Any]
                  ) -> dict[str, jnp.ndarray]:
  """A take's inputs on the device for the per-frame call, with the
  features' precomputed share of pi_step (`fast.feature_terms`, one matrix
  product for the whole take) when the policy reads features. Frames are
  padded (the last one repeated) to `padded_length`; the loop reads only
  the take's own."""
  def pad(x):
    x = np.asarray(x)
    extra = padded_length(x.shape[0]) - x.shape[0]
    return jnp.asarray(np.concatenate([x, np.repeat(x[-1:], extra, 0)])
                       if extra else x)
  dev = {k: pad(v) for k, v in inputs.items()
         if k not in ("cam_pose_prev", FEATURE_TERMS)}
  p_step = _packed(models)[0]
  if "w_phi" in p_step:
    dev[FEATURE_TERMS] = _feature_terms(
        p_step, jnp.asarray(dev["features"], jnp.float32))
  return dev


@functools.lru_cache(maxsize=8)
def _jitted_step(policy, uhc_static):
  del uhc_static  # the cache key: the UHC's static fields
  cfg = policy.cfg

  def f(packed, carry, gh, qv, inputs, t):
    # One host -> device transfer (qv: qpos and qvel) and one back (out) per
    # frame; the take's inputs stay on the device, indexed here.
    p_step, p_uhc, uhc = packed
    q, v = qv[:C.NQ], qv[C.NQ:]
    nxt = {k: x[t + 1] for k, x in inputs.items()}
    nxt["cam_pose_prev"] = inputs["cam_pose"][t]
    c_t = ac.agent_centric_input(q, nxt, cfg)
    carry, mean = fast.step(p_step, cfg, carry, c_t,
                            nxt.get(FEATURE_TERMS), gh)
    target = ac.integrate(q, mean, getattr(cfg, "dt", ac.DT))
    action = fast.uhc_action(p_uhc, uhc, q, v, target)
    ctrl, wrench = uhc_controls(uhc, action, target)
    return carry, jnp.concatenate([ctrl, wrench, target])
  return jax.jit(f)


def main_object(inputs: Mapping[str, np.ndarray]) -> str | None:
  cls = int(np.asarray(inputs["obj_class"]).reshape(-1)[0])
  if cls < 0:
    return None
  return next(n for n, o in objs.OBJECTS.items() if o.class_id == cls)


def _place_object(m, d, scene, name: str | None, pose: np.ndarray) -> None:
  if name is None:
    return
  if name == "box":
    adr = scene.ids.box_qpos_adr
    d.qpos[adr:adr + 7] = pose
    table = scene.ids.object_mocap.get("box")
    if table is not None and table >= 0:  # the table under the box
      d.mocap_pos[table] = [pose[0], pose[1], 0.0]
      d.mocap_quat[table] = np.asarray(rot.heading_quat(
          jnp.asarray(pose[3:], jnp.float32)))
  else:
    k = scene.ids.object_mocap[name]
    d.mocap_pos[k] = pose[:3]
    d.mocap_quat[k] = pose[3:]


def with_prev_camera(inputs: Mapping[str, Any]) -> dict[str, Any]:
  """inputs plus `cam_pose_prev` (T, 7): the camera pose one frame earlier
  (frame 0's own at t = 0), as the init model's context needs."""
  out = dict(inputs)
  cam = np.asarray(inputs["cam_pose"])
  out["cam_pose_prev"] = np.concatenate([cam[:1], cam[:-1]])
  return out


def initial_pose(models: Models, inputs: Mapping[str, np.ndarray]):
  """pi_init's first pose (76,) and velocity (75,) for a take's inputs."""
  q0, v0 = jax.jit(models.policy.initial_state)(
      models.params, {k: jnp.asarray(v) for k, v in
                      with_prev_camera(inputs).items()})
  return np.asarray(q0, np.float64), np.asarray(v0, np.float64)


def estimate_take(models: Models, inputs: Mapping[str, np.ndarray],
                  qpos0: np.ndarray | None = None, scene=None,
                  qvel0: np.ndarray | None = None,
                  progress: bool = False,
                  overlap: bool = True,
                  timings: dict | None = None) -> dict[str, np.ndarray]:
  """One take on C MuJoCo: see the module docstring.

  Args:
    models: `load_models()`.
    inputs: (T, ...) arrays: features, cam_pose, obj_pose, obj_class,
      action (agent_centric's keys; cam_pose_prev is derived).
    qpos0: first pose (76,); default pi_init's.
    qvel0: first velocity (75,); default pi_init's when it gives the pose
      too, else zero (a given pose starts at rest unless this is passed).
    scene: a `build_scene` result holding the take's object (default: one
      built for it).
    progress: a progress bar over the frames.
    overlap: compute the GRU's recurrent product of the next frame while
      the physics runs (default); False waits for it first (the same
      numbers; `egokin bench estimate` times both).
    timings: a dict to add the loop's seconds to, split into "policy" (the
      per-frame jitted call and its transfers) and "physics" (the 15 C
      MuJoCo substeps); `egokin bench estimate` reports the split.
  Returns:
    {"qpos": (T, 76) simulated, "target": (T, 76) kinematic targets (row 0
    = qpos0), "qvel0": (75,) the velocity the simulation started with,
    "obj_pose": (T, 7) the main object's simulated pose (zeros
    without one), "object": name or "", "ctrl": (T - 1, 69) and "wrench":
    (T - 1, 6) the controls each frame applied (PD targets, root residual
    force in the heading frame: replayed from qpos0 through
    `physics.mujoco_policy_step` they give `qpos` again), "head_height": (T,)
    the simulated head's height, "fell": bool, "fall_frame": int or None
    (module doc), "diverged": the first frame whose simulated state
    diverged (`physics.diverged_np`), or None: a fall; from there on the
    arrays hold the last sound frame and the controls are zero (never NaN)}.
  """
  inputs = {k: np.asarray(v) for k, v in inputs.items()}
  n = int(np.asarray(inputs["cam_pose"]).shape[0])
  name = main_object(inputs)
  if scene is None:
    scene = build_scene([] if name is None else [name])
  m = scene.model
  if qpos0 is None:
    qpos0, v0 = initial_pose(models, inputs)
    qvel0 = v0 if qvel0 is None else qvel0
  qvel0 = (np.zeros(C.NV) if qvel0 is None
           else np.asarray(qvel0, np.float64).reshape(C.NV))
  d = _start(scene, name, qpos0, inputs, qvel0)
  step, packed = _step_fn(models), _packed(models)
  carry = models.policy.initial_carry(models.params)
  qpos = np.zeros((n, C.NQ))
  target = np.zeros((n, C.NQ))
  obj = np.zeros((n, 7))
  ctrl = np.zeros((n - 1, C.NU))
  wrench = np.zeros((n - 1, 6))
  qpos[0], target[0] = d.qpos[:C.NQ], qpos0
  obj[0] = _object_pose(m, d, scene, name)
  root = int(scene.ids.pelvis)
  frames = range(n - 1)
  if progress:
    from tqdm.auto import tqdm  # pylint: disable=import-outside-toplevel
    frames = tqdm(frames, desc="estimate", unit="frame")
  dev_inputs = device_inputs(models, inputs)
  gh = _recurrent_terms(packed[0], carry)
  t_policy = t_physics = 0.0
  diverged = None
  for t in frames:
    t0 = time.perf_counter()
    qv = np.concatenate([d.qpos[:C.NQ], d.qvel[:C.NV]]).astype(np.float32)
    carry, out = step(packed, carry, gh, qv, dev_inputs, t)
    out = np.asarray(out, np.float64)
    # The next frame's recurrent product needs only the new carry: dispatched
    # now (asynchronously), XLA computes it while the physics below runs.
    gh = _recurrent_terms(packed[0], carry)
    if not overlap:
      gh.block_until_ready()
    tgt = out[C.NU + 6:]
    ctrl[t], wrench[t] = out[:C.NU], out[C.NU:C.NU + 6]
    t1 = time.perf_counter()
    physics.mujoco_policy_step(m, d, ctrl[t], wrench[t], root_body=root)
    t_policy, t_physics = t_policy + t1 - t0, t_physics + time.perf_counter() - t1
    if physics.diverged_np(d.qpos, d.qvel):
      diverged = t + 1  # a fall: the last finite state held from here
      ctrl[t:], wrench[t:] = 0.0, 0.0
      qpos[t + 1:], target[t + 1:], obj[t + 1:] = qpos[t], target[t], obj[t]
      break
    qpos[t + 1], target[t + 1] = d.qpos[:C.NQ], tgt
    obj[t + 1] = _object_pose(m, d, scene, name)
  if timings is not None:
    timings["policy"] = timings.get("policy", 0.0) + t_policy
    timings["physics"] = timings.get("physics", 0.0) + t_physics
  head_z = head_heights(qpos)
  fall = fall_frame(head_z, diverged)
  return {"qpos": qpos, "target": target, "qvel0": qvel0, "obj_pose": obj,
          "object": name or "", "ctrl": ctrl, "wrench": wrench,
          "head_height": head_z,
          "fell": fall is not None, "fall_frame": fall,
          "diverged": diverged}


def _start(scene, name: str | None, qpos0: np.ndarray, inputs,
           qvel0: np.ndarray | None = None) -> mujoco.MjData:
  """The loop's first state: qpos0 (and qvel0, default rest), the object at
  its frame-0 pose, the PD targets at qpos0's joints."""
  m = scene.model
  d = mujoco.MjData(m)
  d.qpos[:C.NQ] = qpos0
  if qvel0 is not None:
    d.qvel[:C.NV] = qvel0
  _place_object(m, d, scene, name, np.asarray(inputs["obj_pose"][0], np.float64))
  d.ctrl[:] = qpos0[7:]
  mujoco.mj_forward(m, d)
  return d


def replay(scene, inputs: Mapping[str, np.ndarray], qpos0: np.ndarray,
           ctrl: np.ndarray, wrench: np.ndarray,
           qvel0: np.ndarray | None = None) -> np.ndarray:
  """The physics of an `estimate_take` result alone: its controls ("ctrl",
  "wrench") replayed on C MuJoCo from the same first state (qpos0, qvel0 =
  its "qvel0", default rest, and the take's object pose), no policy. Returns qpos (T, 76), `estimate_take`'s
  own when given its result's controls (C MuJoCo is deterministic); the bare
  physics `egokin bench estimate` times against the pipeline."""
  d = _start(scene, main_object(inputs), np.asarray(qpos0, np.float64), inputs,
             qvel0)
  root = int(scene.ids.pelvis)
  qpos = np.zeros((len(ctrl) + 1, C.NQ))
  qpos[0] = d.qpos[:C.NQ]
  for t, (c, w) in enumerate(zip(ctrl, wrench)):
    physics.mujoco_policy_step(scene.model, d, c, w, root_body=root)
    qpos[t + 1] = d.qpos[:C.NQ]
  return qpos


def _object_pose(m, d, scene, name) -> np.ndarray:
  if name is None:
    return np.zeros(7)
  if name == "box":
    adr = scene.ids.box_qpos_adr
    return d.qpos[adr:adr + 7].copy()
  k = scene.ids.object_mocap[name]
  return np.concatenate([d.mocap_pos[k], d.mocap_quat[k]])


def make_batch_estimator(env, models: Models, num_steps: int):
  """Jitted MJX estimator over takes of a `DynaEnv` (the same policy
  functions as `estimate_take`; the env's UHC, `DynaEnv.simulate`):
  (params, clips (B,), qpos0 (B, 76)[, qvel0 (B, 75), default rest]) ->
  simulated qpos (B, num_steps + 1, 76) and kinematic targets (B,
  num_steps, 76). Each take's object starts at
  its estimated first-frame pose (the env's `inputs["obj_pose"][clip, 0]`,
  what `estimate_take` places), not at the library's ground truth. A
  diverged take keeps NaN from the frame it diverged (`physics.diverged`).
  A take's fall: `first_fall` of `head_heights(qpos)` (the same test as
  `estimate_take`; a non-finite height counts as a fall)."""
  policy = models.policy
  step_v = jax.vmap(policy.step, (None, 0, 0))

  def run(params, clips, qpos0, qvel0=None):
    physics.check_env_batch(env, clips.shape[0])  # at trace time
    obj0 = env.inputs["obj_pose"][clips, 0]
    qvel0 = (jnp.zeros((clips.shape[0], C.NV)) if qvel0 is None else qvel0)
    s = jax.vmap(lambda c, q, v, o: env.reset_to(c, 0, qpos=q, qvel=v,
                                                 obj_pose=o))(
        clips, qpos0, qvel0, obj0)
    h = jnp.broadcast_to(policy.initial_carry(params),
                         (clips.shape[0],) + policy.initial_carry(params).shape)

    def body(c, _):
      s, h, dead = c
      h, mean = step_v(params, h, s.obs)
      d, tgt = jax.vmap(env.simulate)(s.data, mean)
      # Once diverged, a take stays NaN (its later frames mean nothing).
      dead = dead | physics.diverged(d.qpos, d.qvel)
      q_out = jnp.where(dead[:, None], jnp.nan, d.qpos[:, :C.NQ])
      frame = jnp.minimum(s.info["frame"] + 1,
                          env.library.lengths[s.info["clip"]] - 1)
      obs = jax.vmap(env.observe)(d.qpos[:, :C.NQ], s.info["clip"], frame)
      s = s.replace(data=d, obs=obs, info=dict(s.info, frame=frame))
      return (s, h, dead), (q_out, tgt)

    dead = jnp.zeros(clips.shape, bool)
    _, (qs, tgts) = jax.lax.scan(body, (s, h, dead), None, length=num_steps)
    qpos = jnp.concatenate([s.data.qpos[None, :, :C.NQ], qs], 0)
    return jnp.swapaxes(qpos, 0, 1), jnp.swapaxes(tgts, 0, 1)

  return jax.jit(run)


def head_heights(qpos: np.ndarray) -> np.ndarray:
  """The head body's height (..., T) of poses (..., T, 76), by the forward
  kinematics of `egokin.kinematics` (MuJoCo's `xpos`, tested against it)."""
  from egokin import kinematics  # pylint: disable=import-outside-toplevel
  pos, _ = kinematics.forward_kinematics(jnp.asarray(qpos, jnp.float32))
  return np.asarray(pos[..., C.HEAD_ID, 2], np.float64)


def video_inputs(video: str, camera: str | None = None,
                 object_name: str | None = None,
                 object_pose: str | None = None, encoder=None,
                 action: str | None = None) -> dict[str, np.ndarray]:
  """A take's inputs from a video file (any OpenCV format; resized and
  resampled to 30 fps), an optional camera-trajectory CSV and an optional
  object (name + "x,y,z,qw,qx,qy,qz" or an object CSV)."""
  from egokin.features import extract  # pylint: disable=import-outside-toplevel
  from egokin.observe import objects as obs_objects  # pylint: disable=import-outside-toplevel
  enc = extract.load_encoder() if encoder is None else encoder
  feats = extract.video_features(enc, video, camera)
  n = int(feats["features"].shape[0])
  cam = np.zeros((n, 7), np.float32)
  if camera is not None:
    pose = np.asarray(feats["camera_pose"], np.float32)
    k = min(n, pose.shape[0])
    cam[:k] = pose[:k]
    cam[k:] = pose[k - 1]
  obj = np.zeros((n, 7), np.float32)
  cls = -1
  if object_pose is not None or object_name is not None:
    if object_pose is None:
      raise ValueError("--object needs --object-pose (x,y,z,qw,qx,qy,qz or "
                       "an object CSV)")
    # One clock: with a camera track, frame k is at its first time plus
    # k / 30 s, and the object CSV's times count on it; without one, from 0.
    t0 = float(feats["camera_time"][0]) if camera is not None else 0.0
    names, poses = obs_objects.load_object_poses(
        object_pose, n, name=object_name,
        times=t0 + np.arange(n) / obs_objects.FPS)
    obj = np.asarray(poses[:, 0], np.float32)
    cls = objs.OBJECTS[names[0]].class_id
  one_hot = np.zeros((n, 4), np.float32)
  act = action or (objs.OBJECTS[object_name].action if object_name else None)
  if act is not None:
    one_hot[:, C.ACTIONS.index(act)] = 1.0
  return {"features": np.asarray(feats["features"], np.float32),
          "cam_pose": cam, "obj_pose": obj,
          "obj_class": np.full((n,), cls, np.int32), "action": one_hot}


def estimate_video(video: str, camera: str | None = None,
                   object_name: str | None = None,
                   object_pose: str | None = None,
                   models: Models | None = None,
                   progress: bool = True) -> dict[str, np.ndarray]:
  """The whole chain from a video file; see `estimate_take`."""
  models = load_models() if models is None else models
  inputs = video_inputs(video, camera, object_name, object_pose)
  out = estimate_take(models, inputs, progress=progress)
  out["inputs"] = inputs
  out["models"] = models.source
  return out
