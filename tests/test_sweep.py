"""Sweeps: a vmapped 2x2 grid on the toy env, via the CLI, vs members alone."""

import json
import os
import subprocess
import sys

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


# Runs in a fresh interpreter pinned to 2 CPUs before jax starts, so XLA's
# intra-op pool has 2 threads on any machine. Prints one JSON line.
_INIT_SCRIPT = r"""
import json, os
os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:2])
import jax, numpy as np
from egokin.envs import PointTracking
from egokin.train import PPOConfig, make_train_state
from egokin.train.ppo import make_ppo_networks

env = PointTracking()
cfg = PPOConfig(**TINY)
keys = jax.random.split(jax.random.PRNGKey(0), 2)
net = make_ppo_networks(env.observation_size, env.action_size, cfg)
init = jax.jit(net.init)
alone = [init(k) for k in keys]
same = lambda batched, i, a: jax.tree.map(
    lambda x, y: np.testing.assert_array_equal(x[i], y), batched, a)
batched = jax.jit(jax.vmap(net.init))(keys)
# What make_sweep_train runs first for every member.
ts = jax.jit(jax.vmap(lambda k: make_train_state(k, env, cfg)))(keys)
for i, k in enumerate(keys):
  same(batched, i, alone[i])
  same(ts.params, i, init(jax.random.split(k, 3)[0]))
w = lambda p: np.asarray(p["value"]["params"]["hidden_2"]["kernel"])
print(json.dumps({"members_differ": float(np.abs(w(alone[0])
                                                 - w(alone[1])).max()),
                  "count": np.asarray(ts.normaliser.count).tolist()}))
"""


@pytest.mark.timeout(300)
def test_vmapped_init_does_not_hang_on_two_cpus():
  # jaxlib 0.10's CPU QR splits a batched call (the orthogonal init of a
  # layer of 64 x 64 or more) into tasks on XLA's pool and blocks a pool
  # thread until they are done: vmapped over 2 keys, the 4 QRs of these 3
  # hidden layers of 64 (policy and value) blocked both threads of a
  # 2-thread pool (hung 4 / 4 tries; (64, 64): 1 / 3; (48, 48): never).
  # Each key is now initialised unbatched, exactly as in a single run.
  tiny = dict(TINY, policy_hidden_sizes=(64, 64, 64),
              value_hidden_sizes=(64, 64, 64))
  env = dict(os.environ, JAX_PLATFORMS="cpu", OPENBLAS_NUM_THREADS="1")
  try:
    proc = subprocess.run(
        [sys.executable, "-c", f"TINY = {tiny!r}\n" + _INIT_SCRIPT], env=env,
        capture_output=True, text=True, timeout=240)
  except subprocess.TimeoutExpired:
    pytest.fail("vmapped init / make_train_state hung (> 240 s)")
  assert proc.returncode == 0, proc.stderr[-4000:]
  res = json.loads(proc.stdout.strip().splitlines()[-1])
  assert res["members_differ"] > 0.1  # two seeds, two inits
  assert res["count"] == [0.0, 0.0]


def test_write_results_marks_members_without_episodes(tmp_path):
  from egokin.train.config import PPOConfig
  members = [{"seed": 0}, {"seed": 1}]
  nan = float("nan")
  metrics = {"episode/return": np.array([[1.0, 3.0], [nan, nan]]),
             "episode/success_rate": np.array([[1.0, 0.5], [nan, nan]]),
             "episode/length": np.array([[4.0, 6.0], [nan, nan]])}
  rows = sweep.write_results(str(tmp_path), PPOConfig(), {"seed": [0, 1]},
                             members, metrics)
  assert rows[0]["final_return"] == 3.0  # last fifth of 2 iterations: 1
  results = json.loads((tmp_path / "results.json").read_text())
  assert results[1]["final_return"] is None
  md = (tmp_path / "results.md").read_text().splitlines()
  assert md[-1] == "| 1 | 1 | - | - | - |" and md[-2] == "| 0 | 0 | 3 | 0.5 | 6 |"
  rows = [json.loads(l) for l in open(tmp_path / "metrics.jsonl")]
  assert len(rows) == 4 and rows[2]["episode/return"] is None


def test_uhc_sweep_builds_the_runs_own_env(tmp_path):
  # `egokin sweep --env uhc` trains the env `egokin train uhc` would: with
  # env.grouped, the grouped env (PPO values sweep; env.<field> values only
  # on dataclass envs such as the toy, and the error says so).
  from egokin.commands.sweep import _load_uhc
  from egokin.envs.grouped import GroupedImitationEnv
  from egokin.envs.imitation import ImitationEnv
  run = {"motions": {"synth": {"n": 2, "seed": 0, "kinds": ["walk", "sit"],
                               "min_seconds": 1, "max_seconds": 1.5}},
         "env": {"objects": ["chair"], "grouped": True},
         "ppo": {"num_envs": 4, "unroll_length": 2, "num_minibatches": 2}}
  path = tmp_path / "run.json"
  path.write_text(json.dumps(run))
  env, cfg = _load_uhc(str(path), ["num_envs=6"])
  assert isinstance(env, GroupedImitationEnv) and cfg.num_envs == 6
  assert env.num_envs == 6
  sweep.check_members(env, [{"policy_lr": 1e-4}])
  with pytest.raises(ValueError, match="no float field"):
    sweep.check_members(env, [{"env.termination_distance": 0.5}])
  run["env"]["grouped"] = False
  path.write_text(json.dumps(run))
  env, _ = _load_uhc(str(path), [])
  assert isinstance(env, ImitationEnv)
