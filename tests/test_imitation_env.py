"""The UHC imitation env: contract, rewards, resets, objects, checkpoints."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egokin.envs import rewards
from egokin.envs.imitation import ImitationConfig, ImitationEnv
from egokin.model import objects as objs
from egokin.motion import synthesize_library


B = 2  # one batch size everywhere: one compilation of reset and step


@pytest.fixture(scope="module")
def library():
  return synthesize_library(3, seed=1, kinds=("walk", "sit", "push"),
                            min_seconds=2, max_seconds=3)


@pytest.fixture(scope="module")
def env(library):
  # Humanoid alone: the cheapest model to compile on CPU.
  return ImitationEnv(library, ImitationConfig(objects=()))


@pytest.fixture(scope="module")
def jitted(env):
  return jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def test_compute_reward_hand_values():
  cfg = rewards.RewardConfig()
  zero = {n: jnp.zeros(()) for n in cfg.terms()}
  r, terms = rewards.compute_reward(zero, cfg)
  assert float(r) == pytest.approx(1.0)
  # Only the end-effector distance is 0.1 m^2: exp(-5 * 0.1) on weight 0.45.
  d = dict(zero, end_effectors=jnp.array(0.1))
  r, terms = rewards.compute_reward(d, cfg)
  expected = (0.3 + 0.1 + 0.45 * np.exp(-0.5) + 0.1 + 0.05) / 1.0
  assert float(r) == pytest.approx(expected, rel=1e-6)
  assert float(terms["end_effectors"]) == pytest.approx(np.exp(-0.5), rel=1e-6)


def test_center_of_mass_weights():
  pos = jnp.zeros((24, 3)).at[0].set(jnp.array([1.0, 0.0, 0.0]))
  mass = jnp.ones(24).at[0].set(3.0)
  np.testing.assert_allclose(rewards.center_of_mass(pos, mass), [3 / 26, 0, 0])


def test_reset_and_step_contract(env, jitted):
  reset, step = jitted
  s = reset(jax.random.split(jax.random.PRNGKey(0), B))
  assert s.obs.shape == (B, env.observation_size)
  assert 640 <= env.observation_size <= 780  # FACTS: about 640-780
  assert env.action_size == 75
  np.testing.assert_array_equal(s.info["steps"], 0)
  s1 = step(s, jnp.zeros((B, env.action_size)))
  assert bool(jnp.all(jnp.isfinite(s1.obs)))
  assert bool(jnp.all((s1.reward > 0) & (s1.reward <= 1)))
  # Holding the target with the PD controller keeps it close for one step.
  assert float(jnp.min(s1.metrics["body_pos_error"])) < 0.1
  for name in rewards.RewardConfig().terms():
    assert s1.metrics[f"reward/{name}"].shape == (B,)
  going = np.asarray(s1.done) == 0
  assert going.any()
  np.testing.assert_array_equal(np.asarray(s1.info["frame"])[going],
                                np.asarray(s.info["frame"])[going] + 1)
  np.testing.assert_array_equal(np.asarray(s1.info["steps"]),
                                np.where(going, 1, 0))


def test_reset_matches_clip_frame(env, library):
  s = jax.jit(env.reset)(jax.random.PRNGKey(3))
  clip, frame = int(s.info["clip"]), int(s.info["frame"])
  ref = np.asarray(library.qpos[clip, frame])
  q = np.asarray(s.data.qpos[:76])
  standing = abs(q[2] - ref[2]) > 1e-6
  if not standing:
    np.testing.assert_allclose(q, ref, atol=1e-6)
  assert 0 <= frame < int(library.lengths[clip]) - 1


def test_fall_terminates_and_resets(env, jitted):
  reset, step = jitted
  s = reset(jax.random.split(jax.random.PRNGKey(0), B))
  # Drop env 0's humanoid 1 m below its target: a fall (> 0.5 m error).
  data = s.data.replace(qpos=s.data.qpos.at[0, 2].add(-1.0))
  s1 = step(s.replace(data=data), jnp.zeros((B, env.action_size)))
  assert float(s1.done[0]) == 1.0 and float(s1.info["truncation"][0]) == 0.0
  assert float(s1.metrics["fell"][0]) == 1.0
  assert int(s1.info["steps"][0]) == 0  # the next episode starts


def test_sample_logits_pick_the_slot(env):
  logits = jnp.full((env.num_starts,), -1e9).at[2].set(0.0)
  s = jax.jit(jax.vmap(lambda k: env.reset(k, logits)))(
      jax.random.split(jax.random.PRNGKey(1), 8))
  np.testing.assert_array_equal(s.info["start_slot"], 2)


def test_starts_spread_over_each_slot(env):
  """A start lies in its slot's frames (never past a clip's second-to-last
  frame), uniformly: a clip's last, shorter slot does not pile its starts
  on the last frame (one-step episodes)."""
  keys = jax.random.split(jax.random.PRNGKey(3), 8192)
  slot, clip, frame, _ = (np.asarray(x) for x in jax.jit(jax.vmap(
      lambda k: env._sample_start(k, None)))(keys))  # pylint: disable=protected-access
  first = np.asarray(env._slot_frame)[slot]  # pylint: disable=protected-access
  last = np.maximum(np.asarray(env.library.lengths)[clip] - 2, 0)
  stride = env.cfg.slot_stride
  assert np.all(frame >= first)
  assert np.all(frame <= np.minimum(first + stride - 1, last))
  checked = 0
  for k in np.unique(slot[first > 0]):
    f = frame[slot == k]
    span = min(stride, int(last[slot == k][0] - first[slot == k][0]) + 1)
    if len(f) < 20 * span:
      continue
    counts = np.bincount(f - f.min(), minlength=span)
    assert counts.max() < 2.0 * len(f) / span, (k, counts)
    checked += 1
  assert checked > 0


def test_truncation_at_clip_end(env, jitted, library):
  reset, step = jitted
  s = reset(jax.random.split(jax.random.PRNGKey(0), B))
  last = library.lengths[s.info["clip"]] - 2
  s = s.replace(info=dict(s.info, frame=last.astype(jnp.int32)))
  s1 = step(s, jnp.zeros((B, env.action_size)))
  np.testing.assert_array_equal(s1.done, 1.0)
  np.testing.assert_array_equal(s1.info["truncation"], 1.0 - s1.metrics["fell"])


def test_save_load_state_steps_identically(env, jitted):
  reset, step = jitted
  s = reset(jax.random.split(jax.random.PRNGKey(5), B))
  a = 0.05 * jax.random.normal(jax.random.PRNGKey(6), (B, env.action_size))
  s = step(s, a)
  restored = jax.vmap(env.load_state)(jax.vmap(env.save_state)(s))
  n1, n2 = step(s, a), step(restored, a)
  np.testing.assert_array_equal(n1.obs, n2.obs)
  np.testing.assert_array_equal(n1.data.qpos, n2.data.qpos)
  np.testing.assert_array_equal(n1.reward, n2.reward)


def test_objects_are_placed_from_the_clip(library):
  env = ImitationEnv(library, ImitationConfig(objects=("chair", "box")))
  names = library.names
  reset = jax.jit(lambda k, l: env.reset(k, l))
  for kind, obj in (("sit", "chair"), ("push", "box")):
    clip = next(i for i, n in enumerate(names) if n.startswith(kind))
    slots = np.flatnonzero(np.asarray(env._slot_clip) == clip)
    logits = jnp.full((env.num_starts,), -1e9).at[slots[0]].set(0.0)
    s = reset(jax.random.PRNGKey(0), logits)
    pose0 = np.asarray(library.obj_pose[clip, 0])
    mocap = env.scene.ids.object_mocap[obj]
    if obj == "chair":
      np.testing.assert_allclose(s.data.mocap_pos[mocap], pose0[:3], atol=1e-6)
    else:  # the table stands under the box's first pose
      np.testing.assert_allclose(s.data.mocap_pos[mocap][:2], pose0[:2], atol=1e-6)
      adr = env.scene.ids.box_qpos_adr
      frame = int(s.info["frame"])
      np.testing.assert_allclose(s.data.qpos[adr:adr + 3],
                                 library.obj_pose[clip, frame, :3], atol=1e-6)
    # The other object is parked far away.
    other = "box" if obj == "chair" else "chair"
    assert float(jnp.linalg.norm(
        s.data.mocap_pos[env.scene.ids.object_mocap[other]][:2])) > 30


def test_mujoco_backend_is_c_mujoco(library):
  """backend="mujoco": the env's policy step is C MuJoCo's. From reset
  states (a sit clip's chair placed by mocap), the batched, nested-batched
  and single step give the qpos of `physics.mujoco_policy_step` on an MjData holding
  the same state and controls (zero warm start), to float32 rounding."""
  import mujoco

  from egokin import physics
  env = ImitationEnv(library, ImitationConfig(objects=("chair",),
                                              backend="mujoco"))
  m = env.scene.model
  sit = int(np.flatnonzero(np.asarray(library.obj_class)
                           == objs.OBJECTS["chair"].class_id)[0])
  s = jax.vmap(lambda c: env.reset_to(c, 0))(jnp.asarray([sit, 0]))
  a = 0.05 * jax.random.normal(jax.random.PRNGKey(4), (2, env.action_size))
  s1 = jax.jit(jax.vmap(env.step))(s, a)
  single = jax.jit(env.step)(jax.tree.map(lambda x: x[0], s), a[0])
  np.testing.assert_array_equal(single.data.qpos, s1.data.qpos[0])
  # Nested vmaps (seeds x envs, as a vmapped sweep steps them): one call.
  nested = jax.jit(jax.vmap(jax.vmap(env.step)))(
      jax.tree.map(lambda x: x[None], s), a[None])
  np.testing.assert_array_equal(nested.data.qpos[0], s1.data.qpos)
  assert not np.any(np.asarray(s1.done))
  for i in range(2):
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(s.data.qpos[i])
    d.qvel[:] = np.asarray(s.data.qvel[i])
    d.mocap_pos[:] = np.asarray(s.data.mocap_pos[i])
    d.mocap_quat[:] = np.asarray(s.data.mocap_quat[i])
    ctrl, wrench = env._ctrl_and_wrench(  # pylint: disable=protected-access
        a[i], s.info["clip"][i], s.info["frame"][i])
    physics.mujoco_policy_step(m, d, np.asarray(ctrl, np.float64),
                               np.asarray(wrench, np.float64),
                               root_body=int(env.scene.ids.pelvis))
    np.testing.assert_allclose(np.asarray(s1.data.qpos[i]), d.qpos,
                               atol=2e-5)
  # A state C MuJoCo has to reset (a velocity above its 1e10 bound) is a
  # divergence, as on MJX: counted, a fall, rewarded nothing, and never the
  # rest pose C MuJoCo put in its place; the other env steps as before.
  bad = s.replace(data=s.data.replace(qvel=s.data.qvel.at[1, 0].set(1e11)))
  s2 = jax.jit(jax.vmap(env.step))(bad, a)
  np.testing.assert_array_equal(np.asarray(s2.metrics["diverged"]), [0, 1])
  np.testing.assert_array_equal(np.asarray(s2.done), [0, 1])
  assert float(s2.reward[1]) == 0.0 and float(s2.reward[0]) > 0.0
  assert all(float(v[1]) == 0.0 for k, v in s2.metrics.items()
             if k.startswith("reward/"))
  np.testing.assert_array_equal(s2.data.qpos[0], s1.data.qpos[0])
  assert np.all(np.isfinite(np.asarray(s2.data.qpos)))
  assert np.all(np.isfinite(np.asarray(s2.obs)))
  d = mujoco.MjData(m)
  d.qpos[:] = np.asarray(s.data.qpos[0])
  d.qvel[0] = 1e11
  physics.mujoco_policy_step(m, d, np.zeros(69), np.zeros(6))
  assert physics.diverged_np(d.qpos, d.qvel) and np.isnan(d.qpos).all()
  # The chair is where the clip puts it, not parked.
  k = env.scene.ids.object_mocap["chair"]
  np.testing.assert_allclose(np.asarray(s.data.mocap_pos[0, k, :2]),
                             np.asarray(library.obj_pose[sit, 0, :2]),
                             atol=1e-6)
  with pytest.raises(ValueError, match="backend"):
    ImitationEnv(library, ImitationConfig(objects=(), backend="warp"))
