"""Data-parallel PPO: 4 forced CPU devices vs the vmapped reference."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np

from egokin.train.normalize import init_normalizer, update_normalizer
from egokin.train.parallel import init_distributed, update_normalizer_across
from egokin.train.ppo import normalize_advantages

# Runs in a fresh interpreter: the device-count flag must precede jax's
# import. Prints one JSON line of checks; asserts inside fail the process.
_SCRIPT = r"""
import json
import jax, numpy as np
from egokin.envs import PointTracking
from egokin.train import PPOConfig
from egokin.train import parallel as par

assert jax.device_count() == 4, jax.devices()
env = PointTracking()
# 8 envs total = 2 per device; 2 minibatches of 8 per device (16 global).
cfg = PPOConfig(num_envs=8, unroll_length=8, num_minibatches=2, num_epochs=2,
                policy_hidden_sizes=(16, 16), value_hidden_sizes=(16, 16),
                policy_lr=3e-3, value_lr=3e-3)
mesh = par.make_mesh()
ts0 = par.make_parallel_train_state(jax.random.PRNGKey(0), env, cfg, 4)
sharded = par.make_sharded_train_step(env, cfg, mesh)
reference = par.make_reference_train_step(env, cfg, 4)
a, b = par.shard_train_state(ts0, mesh), ts0
for _ in range(2):
  a, ma = sharded(a)
  b, mb = reference(b)
w = a.params["policy"]["params"]["out"]["kernel"]
assert len(w.sharding.device_set) == 4, w.sharding
out = {"params": [], "metrics": [], "opt": []}
# Same computation, reductions possibly in another order: rtol 1e-5.
tol = dict(rtol=1e-5, atol=1e-6)
jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, **tol),
             a.params, b.params)
jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, **tol),
             a.opt_state, b.opt_state)
jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, **tol),
             a.normaliser, b.normaliser)
for k in ma:
  np.testing.assert_allclose(ma[k], mb[k], err_msg=k, **tol)
# Params / optimiser state are bit-identical across the 4 devices.
ident = lambda x: bool(np.all(np.asarray(x) == np.asarray(x)[:1]))
print(json.dumps({
    "params_identical": all(jax.tree.leaves(jax.tree.map(ident, a.params))),
    "opt_identical": all(jax.tree.leaves(jax.tree.map(ident, a.opt_state))),
    "local_grad_norm": np.asarray(ma["grad_norm_local/policy"]).tolist(),
    "mean_grad_norm": np.asarray(ma["grad_norm/policy"]).tolist(),
    "count": np.asarray(a.normaliser.count).tolist(),
    "env_differs": bool(np.ptp(np.asarray(a.env_state.obs)[:, 0, 0]) > 0),
}))
"""


def test_sharded_equals_reference_on_4_devices():
  env = dict(os.environ, JAX_PLATFORMS="cpu",
             XLA_FLAGS="--xla_force_host_platform_device_count=4")
  proc = subprocess.run([sys.executable, "-c", _SCRIPT], env=env,
                        capture_output=True, text=True, timeout=300)
  assert proc.returncode == 0, proc.stderr[-4000:]
  res = json.loads(proc.stdout.strip().splitlines()[-1])
  assert res["params_identical"] and res["opt_identical"]
  # Each device's own gradient differs; the applied (pmean'd) one does not.
  local = np.array(res["local_grad_norm"])
  assert np.ptp(local) > 1e-3 * local.mean(), local
  assert np.ptp(res["mean_grad_norm"]) == 0.0
  # Normaliser: 2 iterations x 8 envs x 8 steps, the global count.
  assert res["count"] == [128.0] * 4
  assert res["env_differs"]


def test_normalizer_across_equals_unsharded():
  x = jax.random.normal(jax.random.PRNGKey(3), (4, 6, 5, 3)) * 3.0 + 1.0
  prior = update_normalizer(init_normalizer(3), x[0, :2] * 0.5)
  merged = jax.vmap(lambda b: update_normalizer_across(prior, b, "data"),
                    axis_name="data")(x)
  # Device order = envs concatenated along axis 0.
  direct = update_normalizer(prior, x.reshape(-1, 3))
  for field in ("count", "mean", "m2"):
    got = getattr(merged, field)
    want = getattr(direct, field)
    np.testing.assert_allclose(got, jnp.broadcast_to(want, got.shape),
                               rtol=1e-5, err_msg=field)


def test_advantage_normalisation_across_equals_unsharded():
  adv = jax.random.normal(jax.random.PRNGKey(4), (4, 6)) * 2.0 + 0.5
  mask = jnp.ones((4, 6)).at[1, :4].set(0.0).at[3, 5].set(0.0)
  merged = jax.vmap(lambda a, m: normalize_advantages(a, m, "data"),
                    axis_name="data")(adv, mask)
  # Device order = samples concatenated; masked samples stay 0.
  direct = normalize_advantages(adv.reshape(-1), mask.reshape(-1))
  np.testing.assert_allclose(merged.reshape(-1), direct, rtol=1e-5,
                             atol=1e-6)
  # Not each device's own standardisation (device 1 has 2 samples left).
  local = jax.vmap(normalize_advantages)(adv, mask)
  assert np.abs(np.asarray(local - merged)).max() > 0.1


def test_init_distributed_noop_without_launcher(monkeypatch):
  for var in ("JAX_COORDINATOR_ADDRESS", "SLURM_NTASKS",
              "SLURM_STEP_NODELIST", "SLURM_JOB_NODELIST"):
    monkeypatch.delenv(var, raising=False)
  assert init_distributed() is False
