"""Sweeps: a vmapped 2x2 grid on the toy env, via the CLI, vs members alone."""

import json

import jax
import numpy as np
import pytest

from egokin.cli import main
from egokin.envs import PointTracking
from egokin.train import PPOConfig, make_train
from egokin.train import sweep

TINY = dict(num_envs=8, unroll_length=8, num_minibatches=2, num_epochs=2,
            policy_hidden_sizes=(16, 16), value_hidden_sizes=(16, 16),
            policy_lr=3e-3, value_lr=3e-3, total_iterations=3)
GRID = {"policy_lr": [1e-3, 1e-2], "log_std": [-2.3, -1.0], "seed": [1],
        "env.w_track": [0.7]}
ITERS = 3


def test_grid_expansion_and_checks():
  members = sweep.expand_grid({"a": [1, 2], "b": [3, 4, 5]})
  assert len(members) == 6 and members[1] == {"a": 1, "b": 4}
  env = PointTracking()
  with pytest.raises(ValueError, match="not sweepable"):
    sweep.check_members(env, sweep.expand_grid({"num_envs": [8, 16]}))
  with pytest.raises(ValueError, match="no float field"):
    sweep.check_members(env, sweep.expand_grid({"env.clip_length": [4]}))


def test_cli_sweep_members_differ_and_equal_alone(tmp_path):
  cfg_path, grid_path = tmp_path / "ppo.json", tmp_path / "grid.json"
  cfg_path.write_text(json.dumps(TINY))
  grid_path.write_text(json.dumps(GRID))
  out = tmp_path / "sweep"
  assert main(["sweep", str(cfg_path), "--grid", str(grid_path), "--env",
               "toy", "--out", str(out), "--iterations", str(ITERS)]) == 0

  results = json.loads((out / "results.json").read_text())
  assert [r["member"] for r in results] == [0, 1, 2, 3]
  assert [(r["policy_lr"], r["log_std"]) for r in results] == [
      (1e-3, -2.3), (1e-3, -1.0), (1e-2, -2.3), (1e-2, -1.0)]
  assert "final_return" in (out / "results.md").read_text()
  rows = [json.loads(l) for l in open(out / "metrics.jsonl")]
  assert len(rows) == 4 * ITERS and {r["member"] for r in rows} == {0, 1, 2,
                                                                    3}
  by_member = lambda k: np.array([[r[k] for r in rows if r["member"] == m]
                                  for m in range(4)], dtype=float)
  loss = by_member("loss/total")
  # Different lrs / log-stds give different runs (same seed and envs).
  for i in range(4):
    for j in range(i + 1, 4):
      assert not np.allclose(loss[i, 1:], loss[j, 1:]), (i, j)
  # log_std is traced: the constant entropy follows it.
  ent = by_member("policy/entropy")[:, 0]
  assert ent[1] > ent[0] and np.isclose(ent[1], ent[3])

  # Member 3 run alone with plain floats (make_train, math.exp log-std).
  env = PointTracking()
  member = sweep.expand_grid(GRID)[3]
  cfg = sweep.member_config(PPOConfig(**TINY), member)
  assert (cfg.policy_lr, cfg.log_std, cfg.seed) == (1e-2, -1.0, 1)
  alone_env = sweep.member_env(env, member)
  assert alone_env.w_track == 0.7
  _, m_alone = jax.jit(make_train(alone_env, cfg, ITERS))(
      jax.random.PRNGKey(cfg.seed))
  # Batched matmuls may sum in another order: rtol 1e-4 (as the seed-vmap
  # test of tests/test_train_loop.py).
  for k, v in m_alone.items():
    got = by_member(k)[3]
    want = np.asarray(v, dtype=float)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5, err_msg=k)
