"""Grouped imitation envs: partition, env split, slot / clip bookkeeping,
the batched contract, and (slow) PPO training and exact resume on them."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egokin.envs.base import State
from egokin.envs.grouped import (GroupLayout, GroupedImitationEnv,
                                 partition_clips, split_envs)
from egokin.envs.imitation import ImitationConfig
from egokin.motion import synthesize_library
from egokin.train import uhc

ROOT = pathlib.Path(__file__).resolve().parents[1]
ALL = ("chair", "box", "obstacle", "platform")


# Pure helpers (no MJX) --------------------------------------------------------


def test_partition_by_object_class():
  # classes: chair 0, box 1, obstacle 2, platform 3, none -1.
  cls = np.array([-1, 0, -1, 3, 1, 0])
  parts = partition_clips(cls, ALL)
  assert [o for o, _ in parts] == [(), ("chair",), ("box",), ("platform",)]
  assert [i.tolist() for _, i in parts] == [[0, 2], [1, 5], [4], [3]]
  # Objects the env does not place: their clips play without them.
  parts = partition_clips(cls, ("chair",))
  assert [(o, i.tolist()) for o, i in parts] == [((), [0, 2, 3, 4]),
                                                 (("chair",), [1, 5])]
  # Explicit groups: object clips to the first group holding the object,
  # plain clips to the group with the fewest objects.
  parts = partition_clips(cls, ALL, [("chair", "platform"), ("box",), ()])
  assert [(o, i.tolist()) for o, i in parts] == [
      (("chair", "platform"), [1, 3, 5]), (("box",), [4]), ((), [0, 2])]
  with pytest.raises(ValueError, match="no group holds"):
    partition_clips(cls, ALL, [(), ("chair",)])
  with pytest.raises(ValueError, match="not among the env's objects"):
    partition_clips(cls, ("chair",), [("box",)])


def test_split_envs_hand_values():
  # Quotas 6, 2, 2: exact.
  np.testing.assert_array_equal(split_envs([30, 10, 10], 10), [6, 2, 2])
  # Quotas 3.92, 0.04, 0.04 -> floors 3, 0, 0; the remainder to group 0
  # (4, 0, 0); then each empty group takes one env from group 0.
  np.testing.assert_array_equal(split_envs([100, 1, 1], 4), [2, 1, 1])
  # Quotas 0.53, 3.47 -> floors 0, 3; remainder .53 > .47 -> group 0.
  np.testing.assert_array_equal(split_envs([2, 13], 4), [1, 3])
  # Equal remainders: the lower group index first.
  np.testing.assert_array_equal(split_envs([1, 1, 1], 4), [2, 1, 1])
  with pytest.raises(ValueError, match="at least one env"):
    split_envs([5, 5, 5], 2)
  with pytest.raises(ValueError, match="positive slot counts"):
    split_envs([5, 0], 4)


def test_split_envs_sums_and_stays_near_quota():
  rng = np.random.default_rng(0)
  for _ in range(200):
    g = int(rng.integers(1, 6))
    slots = rng.integers(1, 400, size=g)
    n = int(rng.integers(g, 5000))
    counts = split_envs(slots, n)
    assert counts.sum() == n and counts.min() >= 1
    quota = n * slots / slots.sum()
    if quota.min() >= 1:  # no raise to 1 needed: within one of the quota
      assert np.all(np.abs(counts - quota) < 1), (slots, n, counts)
    np.testing.assert_array_equal(counts, split_envs(slots, n))


LAYOUT = GroupLayout(env_counts=(2, 3), slot_counts=(4, 5),
                     clip_ids=(np.array([1, 3], np.int32),
                               np.array([0, 2, 4], np.int32)))


def _fake_state():
  """A global batch of 5 envs: 2 of group 0 (clips 1, 3), 3 of group 1."""
  return State(
      data=({"q": jnp.arange(2.0)}, {"q": jnp.arange(3.0) + 10}),
      obs=jnp.arange(10.0).reshape(5, 2), reward=jnp.arange(5.0),
      done=jnp.array([0.0, 1.0, 0.0, 0.0, 1.0]),
      metrics={"fell": jnp.arange(5.0) * 0.1},
      info={"clip": jnp.array([3, 1, 0, 4, 2], jnp.int32),
            "start_slot": jnp.array([0, 3, 4, 8, 6], jnp.int32),
            "steps": jnp.arange(5, dtype=jnp.int32),
            "rng": jnp.arange(10, dtype=jnp.uint32).reshape(5, 2)})


def test_layout_split_to_group_terms():
  assert (LAYOUT.num_envs, LAYOUT.num_starts) == (5, 9)
  np.testing.assert_array_equal(LAYOUT.local_clip(), [0, 0, 1, 1, 2])
  g0, g1 = LAYOUT.split(_fake_state())
  np.testing.assert_array_equal(g0.info["clip"], [1, 0])  # clips 3, 1
  np.testing.assert_array_equal(g0.info["start_slot"], [0, 3])
  np.testing.assert_array_equal(g1.info["clip"], [0, 2, 1])  # clips 0, 4, 2
  np.testing.assert_array_equal(g1.info["start_slot"], [0, 4, 2])
  np.testing.assert_array_equal(g1.obs, [[4, 5], [6, 7], [8, 9]])
  np.testing.assert_array_equal(g1.done, [0, 0, 1])
  np.testing.assert_allclose(g1.metrics["fell"], [0.2, 0.3, 0.4])
  np.testing.assert_array_equal(g1.info["rng"][0], [4, 5])
  np.testing.assert_array_equal(g1.data["q"], [10, 11, 12])


def test_layout_join_inverts_split():
  s = _fake_state()
  back = LAYOUT.join(LAYOUT.split(s))
  assert jax.tree.structure(back) == jax.tree.structure(s)
  jax.tree.map(np.testing.assert_array_equal, back, s)
  # Jit-safe: the same under jit.
  jax.tree.map(np.testing.assert_array_equal,
               jax.jit(lambda x: LAYOUT.join(LAYOUT.split(x)))(s), s)


def test_layout_logit_slices():
  logits = jnp.arange(9.0)
  np.testing.assert_array_equal(LAYOUT.logits(logits, 0), [0, 1, 2, 3])
  np.testing.assert_array_equal(LAYOUT.logits(logits, 1), [4, 5, 6, 7, 8])
  assert LAYOUT.logits(None, 1) is None


def test_run_config_grouped_switch(tmp_path):
  assert not uhc.is_grouped(uhc.load_run_config(None).env)
  cfg = uhc.load_run_config(None, ["env.grouped=true"])
  assert uhc.is_grouped(cfg.env)
  assert uhc.make_env_config(cfg.env) == ImitationConfig()  # not a field
  with pytest.raises(TypeError, match="env.grouped must be true or false"):
    uhc.load_run_config(None, ["env.grouped=1"])
  with pytest.raises(ValueError, match="expected a JSON value"):
    uhc.load_run_config(None, ["env.grouped=yes"])
  plain = json.loads((ROOT / "experiments/uhc_h100.json").read_text())
  grouped = json.loads((ROOT / "experiments/uhc_h100_grouped.json").read_text())
  plain["env"]["grouped"] = True
  assert grouped == plain
  assert uhc.is_grouped(uhc.load_run_config(
      str(ROOT / "experiments/uhc_h100_grouped.json")).env)


# The env (built, reset eagerly; no MJX step compiled) ------------------------

# walk (no object, 2 slots) + sit (the chair, 13 slots): 4 envs split 1 / 3.
N_ENVS = 4


@pytest.fixture(scope="module")
def library():
  return synthesize_library(2, seed=1, kinds=("walk", "sit"), min_seconds=2,
                            max_seconds=3)


@pytest.fixture(scope="module")
def genv(library):
  return GroupedImitationEnv(library, ImitationConfig(objects=("chair",)),
                             num_envs=N_ENVS)


def test_groups_models_and_split(genv, library):
  assert genv.batched and genv.group_objects == ((), ("chair",))
  assert [e.scene.objects for e in genv.envs] == [(), ("chair",)]
  assert [e.library.names for e in genv.envs] == [(library.names[0],),
                                                  (library.names[1],)]
  assert genv.env_counts == (1, 3) and genv.num_envs == N_ENVS
  assert genv.num_starts == sum(e.num_starts for e in genv.envs) == 15
  assert genv.observation_size == genv.envs[0].observation_size
  assert genv.action_size == 75
  # The humanoid alone has no mocap bodies; the chair group one.
  assert [e.mx.nmocap for e in genv.envs] == [0, 1]
  other = genv.with_num_envs(16)
  assert other.envs is genv.envs and other.num_envs == 16
  assert sum(other.env_counts) == 16 and genv.num_envs == N_ENVS


@pytest.fixture(scope="module")
def reset_state(genv):
  return genv.reset(jax.random.split(jax.random.PRNGKey(3), N_ENVS))


def test_reset_concatenates_groups_with_global_ids(genv, reset_state, library):
  s = reset_state
  keys = jax.random.split(jax.random.PRNGKey(3), N_ENVS)
  assert s.obs.shape == (N_ENVS, genv.observation_size)
  assert isinstance(s.data, tuple) and len(s.data) == 2
  assert s.data[0].qpos.shape[0] == 1 and s.data[1].qpos.shape[0] == 3
  np.testing.assert_array_equal(s.info["clip"], [0, 1, 1, 1])
  n0 = genv.envs[0].num_starts
  assert s.info["start_slot"][0] < n0 and np.all(s.info["start_slot"][1:] >= n0)
  # Rows of group 1 are exactly its own env's reset from the same keys.
  own = jax.vmap(genv.envs[1].reset)(keys[1:])
  np.testing.assert_array_equal(s.obs[1:], own.obs)
  np.testing.assert_array_equal(s.info["frame"][1:], own.info["frame"])
  np.testing.assert_array_equal(s.info["start_slot"][1:],
                                own.info["start_slot"] + n0)
  # Each row starts at the root position of its (global) clip and frame,
  # standing start or not.
  root = np.concatenate([np.asarray(d.qpos[:, :2]) for d in s.data])
  np.testing.assert_array_equal(
      root, np.asarray(library.qpos)[np.asarray(s.info["clip"]),
                                     np.asarray(s.info["frame"]), :2])


def test_reset_draws_from_each_groups_logit_slice(genv):
  n0 = genv.envs[0].num_starts
  # Global logits: one allowed slot per group (slot 1 of the walk group,
  # global slot n0 + 5 of the sit group).
  logits = jnp.full((genv.num_starts,), -1e9).at[1].set(0.0).at[n0 + 5].set(0)
  s = genv.reset(jax.random.split(jax.random.PRNGKey(4), N_ENVS), logits)
  np.testing.assert_array_equal(s.info["start_slot"], [1, n0 + 5, n0 + 5,
                                                       n0 + 5])
  # Slot 5 of the sit group starts in frames [150, 180) of the sit clip.
  assert np.all((s.info["frame"][1:] >= 150) & (s.info["frame"][1:] < 180))
  with pytest.raises(ValueError, match="expected num_envs = 4"):
    genv.reset(jax.random.split(jax.random.PRNGKey(4), 3))


def test_step_keeps_the_state_structure(genv, reset_state):
  # Traced, not compiled: reset, step and load_state give one structure.
  out = jax.eval_shape(genv.step, reset_state,
                       jnp.zeros((N_ENVS, genv.action_size)),
                       jnp.zeros((genv.num_starts,)))
  shapes = lambda t: jax.tree.map(lambda x: (x.shape, x.dtype), t)  # noqa
  assert shapes(out) == shapes(reset_state)
  assert out.metrics["fell"].shape == (N_ENVS,)


def test_save_load_round_trip(genv, reset_state):
  saved = genv.save_state(reset_state)
  assert sorted(saved) == ["group0", "group1"]
  assert "mocap_pos" not in saved["group0"]  # orbax refuses empty arrays
  np.testing.assert_array_equal(saved["group1"]["info"]["clip"], [0, 0, 0])
  back = genv.load_state(saved)
  np.testing.assert_array_equal(back.obs, reset_state.obs)
  np.testing.assert_array_equal(back.info["clip"], reset_state.info["clip"])
  for a, b in zip(back.data, reset_state.data):
    np.testing.assert_array_equal(a.qpos, b.qpos)
    np.testing.assert_array_equal(a.mocap_pos, b.mocap_pos)


def test_eval_traces_with_its_own_env_count(genv):
  # make_eval resizes a batched env to eval_envs (traced, not compiled).
  from egokin.policies import make_ppo_networks
  from egokin.train import PPOConfig
  from egokin.train.normalize import init_normalizer
  from egokin.train.ppo import make_eval
  cfg = PPOConfig(**dict(TINY, eval_envs=6, eval_steps=2))
  params = make_ppo_networks(genv.observation_size, genv.action_size,
                             cfg).init(jax.random.PRNGKey(0))
  out = jax.eval_shape(make_eval(genv, cfg), params,
                       init_normalizer(genv.observation_size),
                       jax.random.PRNGKey(1))
  assert out["eval/reward"].shape == () and genv.num_envs == N_ENVS


# Training (slow: one MJX step compile per group) ----------------------------

TINY = dict(num_envs=N_ENVS, unroll_length=2, num_minibatches=2,
            num_epochs=1, policy_hidden_sizes=(16,), value_hidden_sizes=(16,),
            checkpoint_every=1, keep_checkpoints=3, total_iterations=2,
            eval_every=0, seed=0)


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_grouped_training_and_exact_resume(genv, tmp_path):
  from egokin.train import PPOConfig, make_train_step
  from egokin.train import uhc_eval
  from egokin.train.loop import train
  cfg = PPOConfig(**TINY)
  step = make_train_step(genv, cfg)
  quiet = lambda i, m: None  # noqa: E731
  ts_full, hist_full = train(genv, cfg, str(tmp_path / "full"),
                             progress_fn=quiet, train_step=step)
  m = hist_full[-1][1]
  for k in ("loss/total", "loss/value", "rollout/reward",
            "env/reward/joint_rotation", "env/body_pos_error"):
    assert np.isfinite(m[k]), k
  assert 0.0 < m["rollout/reward"] <= 1.0
  assert m["sampler/coverage"] > 0.0

  half = str(tmp_path / "half")
  ts_a, hist_a = train(genv, PPOConfig(**dict(TINY, total_iterations=1)),
                       half, progress_fn=quiet, train_step=step)
  with pytest.warns(UserWarning, match="total_iterations"):
    ts_b, hist_b = train(genv, cfg, half, resume=True, progress_fn=quiet,
                         train_step=step)
  jax.tree.map(np.testing.assert_array_equal, ts_full.params, ts_b.params)
  jax.tree.map(np.testing.assert_array_equal, ts_full.env_state.obs,
               ts_b.env_state.obs)
  for (_, ma), (_, mb) in zip(hist_full, hist_a + hist_b):
    for k in ma:
      if not k.startswith("time/"):
        np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)

  # uhc_eval restores a grouped run (its template is the grouped env).
  run = {"motions": {"synth": {"n": 2, "seed": 1, "kinds": ["walk", "sit"],
                               "min_seconds": 2, "max_seconds": 3}},
         "env": {"objects": ["chair"], "grouped": True}, "ppo": TINY}
  (tmp_path / "full" / "run.json").write_text(json.dumps(run))
  restored, rcfg = uhc_eval.restore_run(str(tmp_path / "full"))
  assert uhc.is_grouped(rcfg.env) and int(restored.iteration) == 2
  jax.tree.map(np.testing.assert_array_equal, restored.params, ts_full.params)
