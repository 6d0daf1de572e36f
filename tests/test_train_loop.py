"""Host loop: learning, exact resume, signal stop, config, seeds."""

import json
import os
import signal

import jax
import numpy as np
import pytest

from egokin.envs import PointTracking
from egokin.train import PPOConfig, make_train_state, make_train_step
from egokin.train.checkpoint import StopRequest, restore_latest
from egokin.train.loop import history_array, train

# Tiny but real: 32 envs x 16 steps, 4 minibatches, 4 epochs. A larger
# policy learning rate than UHC's 5e-5 so the toy learns in tens of
# iterations; the fixed log-std stays UHC's -2.3.
SMALL = dict(num_envs=32, unroll_length=16, num_minibatches=4, num_epochs=4,
             policy_hidden_sizes=(32, 32), value_hidden_sizes=(32, 32),
             policy_lr=3e-3, value_lr=3e-3, checkpoint_every=3,
             keep_checkpoints=5, total_iterations=6)


@pytest.fixture(scope="module")
def env():
  return PointTracking()


@pytest.fixture(scope="module")
def cfg():
  return PPOConfig(**SMALL)


@pytest.fixture(scope="module")
def train_step(env, cfg):
  return make_train_step(env, cfg)


@pytest.fixture(scope="module")
def full_run(env, cfg, train_step, tmp_path_factory):
  """The reference: 6 iterations in one go."""
  out = str(tmp_path_factory.mktemp("full"))
  return train(env, cfg, out, progress_fn=lambda i, m: None,
               train_step=train_step)


def _assert_same_run(ts_a, hist_a, ts_b, hist_b):
  # Same program, same inputs, same CPU: bit-identical.
  jax.tree.map(np.testing.assert_array_equal, ts_a.params, ts_b.params)
  jax.tree.map(np.testing.assert_array_equal, ts_a.opt_state, ts_b.opt_state)
  assert [i for i, _ in hist_a] == [i for i, _ in hist_b]
  for (_, ma), (_, mb) in zip(hist_a, hist_b):
    assert ma.keys() == mb.keys()
    for k in ma:
      if not k.startswith("time/"):  # wall-clock timings differ
        np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)


def test_training_improves_return(env, train_step, tmp_path):
  # The step does not depend on total_iterations / eval / checkpoint
  # settings, so the module's compiled step is reused.
  # 60 iterations: the update normalises with the rollout's statistics
  # (docs/UHC.md), which on this env costs ~15 iterations against
  # normalising with the updated ones; both reach the clip ends.
  cfg = PPOConfig(**dict(SMALL, total_iterations=60, checkpoint_every=100,
                         eval_every=20, eval_envs=16, eval_steps=40))
  ts, hist = train(env, cfg, str(tmp_path), progress_fn=lambda i, m: None,
                   train_step=train_step)
  ret = history_array(hist, "episode/return")
  start, end = np.nanmean(ret[:3]), np.nanmean(ret[-5:])
  # A near-zero policy falls off the target within ~10 steps (return ~7); a
  # tracking policy reaches the clip ends (return ~30).
  assert end > start + 10.0, (start, end)
  success = history_array(hist, "episode/success_rate")
  assert success[-5:].mean() > success[:3].mean() + 0.2, success
  assert "eval/return" in hist[19][1] and "eval/return" not in hist[18][1]
  assert int(ts.iteration) == 60
  assert os.path.isdir(tmp_path / "ckpt_60")


def test_resume_equals_uninterrupted(env, cfg, train_step, full_run,
                                     tmp_path):
  ts_full, hist_full = full_run
  out = str(tmp_path)
  # First half with the default progress (tqdm + TensorBoard + jsonl).
  ts_half, hist_half = train(
      env, PPOConfig(**dict(SMALL, total_iterations=3)), out,
      train_step=train_step)
  assert int(ts_half.iteration) == 3 and os.path.isdir(tmp_path / "ckpt_3")
  rows = [json.loads(l) for l in open(tmp_path / "metrics.jsonl")]
  assert [r["iteration"] for r in rows] == [1, 2, 3]
  assert os.listdir(tmp_path / "tb")
  saved = json.load(open(tmp_path / "config.json"))
  assert PPOConfig.from_dict(saved).total_iterations == 3

  # "New process": fresh env, config and compiled step; restore from disk.
  with pytest.warns(UserWarning, match="total_iterations"):
    ts_rest, hist_rest = train(PointTracking(), PPOConfig(**SMALL), out,
                               resume=True, progress_fn=lambda i, m: None)
  _assert_same_run(ts_full, hist_full, ts_rest, hist_half + hist_rest)
  assert os.path.isdir(tmp_path / "ckpt_6")


def test_signal_writes_checkpoint_and_resume_continues(env, cfg, train_step,
                                                       full_run, tmp_path):
  ts_full, hist_full = full_run
  out = str(tmp_path)
  before = signal.getsignal(signal.SIGINT)  # SIG_IGN in a background job

  def interrupt_at_2(i, m):
    if i == 2:
      os.kill(os.getpid(), signal.SIGINT)

  ts_a, hist_a = train(env, cfg, out, progress_fn=interrupt_at_2,
                       train_step=train_step)
  assert int(ts_a.iteration) == 2  # stopped, not every-3 checkpoint
  assert sorted(os.listdir(tmp_path)).count("ckpt_2") == 1
  assert signal.getsignal(signal.SIGINT) is before  # handler restored
  restored, saved_cfg = restore_latest(
      out, make_train_state(jax.random.PRNGKey(1), env, cfg), env)
  assert int(restored.iteration) == 2 and saved_cfg == cfg.to_dict()

  ts_b, hist_b = train(env, cfg, out, resume=True,
                       progress_fn=lambda i, m: None, train_step=train_step)
  _assert_same_run(ts_full, hist_full, ts_b, hist_a + hist_b)


def test_fresh_run_refuses_existing_checkpoints(env, cfg, train_step,
                                                full_run, tmp_path):
  train(env, PPOConfig(**dict(SMALL, total_iterations=1)), str(tmp_path),
        progress_fn=lambda i, m: None, train_step=train_step)
  with pytest.raises(FileExistsError, match="resume=True"):
    train(env, cfg, str(tmp_path), progress_fn=lambda i, m: None,
          train_step=train_step)
  with pytest.raises(FileNotFoundError):
    train(env, cfg, str(tmp_path / "other"), resume=str(tmp_path / "none"),
          progress_fn=lambda i, m: None, train_step=train_step)


def test_stop_request_second_signal_raises():
  before = signal.getsignal(signal.SIGINT)  # SIG_IGN in a background job
  with StopRequest() as stop:
    os.kill(os.getpid(), signal.SIGTERM)
    assert stop.requested and stop.signum == signal.SIGTERM
    with pytest.raises(KeyboardInterrupt):
      os.kill(os.getpid(), signal.SIGINT)
  assert signal.getsignal(signal.SIGINT) is before


def test_vmap_over_seeds(env, cfg, train_step):
  keys = jax.random.split(jax.random.PRNGKey(0), 2)
  # One compilation for the batched init and step (the sweep lever).
  ts, metrics = jax.jit(jax.vmap(
      lambda k: train_step(make_train_state(k, env, cfg))))(keys)
  assert metrics["loss/total"].shape == (2,)
  w = ts.params["policy"]["params"]["out"]["kernel"]
  assert not np.allclose(w[0], w[1])
  # Seed 1 alone gives the same result up to float reassociation (batched
  # matmuls may sum in another order).
  # (Committed like the loop's states, to reuse the module's compilation.)
  single, m1 = train_step(jax.device_put(make_train_state(keys[1], env, cfg),
                                         jax.local_devices()[0]))
  np.testing.assert_allclose(w[1], single.params["policy"]["params"]["out"]
                             ["kernel"], rtol=1e-4, atol=1e-6)
  np.testing.assert_allclose(metrics["loss/value"][1], m1["loss/value"],
                             rtol=1e-4)


# Config -----------------------------------------------------------------


def test_config_json_round_trip():
  cfg = PPOConfig(**SMALL).replace_from_strings(["value_clip_eps=0.2"])
  back = PPOConfig.from_json(cfg.to_json())
  assert back == cfg and isinstance(back.policy_hidden_sizes, tuple)
  with pytest.raises(ValueError, match="unknown PPOConfig keys"):
    PPOConfig.from_dict(dict(cfg.to_dict(), lr=1.0))
  with pytest.raises(TypeError, match="num_envs must be an int"):
    PPOConfig.from_dict(dict(cfg.to_dict(), num_envs=2.5))


def test_config_set_overrides():
  cfg = PPOConfig().replace_from_strings(
      ["num_envs=64", "gamma=0.9", "normalize_observations=false",
       "policy_hidden_sizes=2048,1024,512", "value_hidden_sizes=[64, 64]",
       "sampler_mode=success", "policy_lr=1e-4"])
  assert cfg.num_envs == 64 and cfg.gamma == 0.9
  assert cfg.normalize_observations is False
  assert cfg.policy_hidden_sizes == (2048, 1024, 512)
  assert cfg.value_hidden_sizes == (64, 64)
  assert cfg.sampler_mode == "success" and cfg.policy_lr == 1e-4
  for bad, err, msg in [
      ("num_envs=1.5", TypeError, "num_envs must be an int"),
      ("gamma=high", TypeError, "gamma must be a float"),
      ("use_sampler=maybe", TypeError, "use_sampler must be a bool"),
      ("policy_hidden_sizes=a,b", TypeError, "list of ints"),
      ("num_env=4", ValueError, "unknown PPOConfig key 'num_env'.*num_envs"),
      ("num_envs", ValueError, "key=value"),
      ("gamma=1.5", ValueError, r"gamma must be in \[0, 1\]"),
      ("sampler_mode=best", ValueError, "sampler_mode must be one of"),
      ("num_minibatches=7", ValueError, "not divisible"),
  ]:
    with pytest.raises(err, match=msg):
      PPOConfig().replace_from_strings([bad])
