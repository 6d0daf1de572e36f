"""`egokin bench uhc`: the egokin trainer's row, the Brax adapter and Brax's
own ppo.train on it (CPU, tiny: humanoid-only scene, 2 envs, unroll 2)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egokin.bench import uhc
from egokin.envs.imitation import ImitationConfig
from egokin.train.config import PPOConfig

TINY = PPOConfig(num_envs=2, unroll_length=2, num_minibatches=2,
                 num_epochs=1, policy_hidden_sizes=(16,),
                 value_hidden_sizes=(16,))


@pytest.fixture(scope="module")
def env():
  return uhc.make_env((), clips=2, kinds=("walk", "crouch"), min_seconds=2,
                      max_seconds=3, config=ImitationConfig(objects=()))


def _check_rates(row):
  for k in ("policy_steps_per_s", "physics_steps_per_s", "iteration_s",
            "compile_s"):
    assert math.isfinite(row[k]) and row[k] > 0, (k, row[k])
  assert row["physics_steps_per_s"] == pytest.approx(
      15 * row["policy_steps_per_s"])


def test_brax_adapter_reset(env):
  from brax.envs import base as brax_base
  from egokin.envs import brax_adapter
  adapter = brax_adapter.BraxAdapter(env)
  assert isinstance(adapter, brax_base.Env)
  assert adapter.observation_size == env.observation_size
  assert adapter.action_size == 75 and adapter.backend == "mjx"
  wrapped = brax_adapter.wrap_for_training(adapter)
  state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
  assert isinstance(state, brax_base.State)
  assert state.obs.shape == (3, env.observation_size)
  assert state.pipeline_state.qpos.shape[0] == 3
  assert state.info["truncation"].shape == (3,)
  assert set(state.info["episode_metrics"]) >= {"sum_reward", "length"}
  one = adapter.to_egokin(jax.tree.map(lambda x: x[0], state))
  assert int(one.info["steps"]) == 0


def test_brax_rollout_env_matches_the_trained_one(env):
  # The rollout timed alone runs under the wrappers ppo.train used.
  from brax.envs import wrappers
  from egokin.envs import brax_adapter
  mine = uhc.brax_training_env(env)
  assert type(mine) is type(brax_adapter.wrap_for_training(
      brax_adapter.BraxAdapter(env)))
  default = uhc.brax_training_env(env, default_wrap=True)
  assert isinstance(default, wrappers.training.AutoResetWrapper)
  chain = [default]
  while hasattr(chain[-1], "env"):
    chain.append(chain[-1].env)
  episode = [w for w in chain
             if isinstance(w, wrappers.training.EpisodeWrapper)]
  assert len(episode) == 1
  assert episode[0].episode_length == env.cfg.max_episode_steps
  assert isinstance(chain[-2], brax_adapter.BraxAdapter) and chain[-1] is env
  assert not isinstance(mine, wrappers.training.AutoResetWrapper)


def test_bench_egokin_row(env, tmp_path):
  row = uhc.bench_egokin(env, TINY, iterations=1, warmup=0, split=True,
                         profile_dir=str(tmp_path / "prof"))
  # One more iteration traced after the timed one, summarised in the row.
  prof = row["profile"]
  assert prof["trace"].startswith(str(tmp_path / "prof"))
  host = prof["processes"]["/host:CPU"]
  assert host["total_ms"] > 0 and host["events"] >= len(host["top"]) > 0
  _check_rates(row)
  assert row["trainer"] == "egokin" and row["envs"] == 2
  assert row["ppo"]["num_envs"] == 2 and row["init_s"] > 0
  assert row["policy_steps_per_s"] == pytest.approx(4 / row["iteration_s"])
  assert row["rollout_s"] > 0 and not row["donate"]
  assert row["rest_s"] == pytest.approx(row["iteration_s"] - row["rollout_s"])
  assert row["timed_from"] == 1 and len(row["iteration_times"]) == 1
  assert row["iteration_times"][0] == row["iteration_s"]


def test_egokin_is_timed_at_brax_s_iterations():
  # Brax times the last of its 3 epochs: with 2 steps an epoch, iterations
  # 5-6. egokin's default warm-up is 4 iterations (or 2 scanned calls of 2),
  # so its timed iterations are 5-6 too.
  assert uhc.BRAX_EPOCHS == 3 and uhc.brax_timed_from(2) == 5
  assert uhc.aligned_warmup(2) + 1 == 5
  assert uhc.aligned_warmup(2, scan=True) * 2 + 1 == 5
  assert uhc.brax_timed_from(1) == uhc.aligned_warmup(1) + 1 == 3


@pytest.mark.slow
def test_bench_egokin_scan_row(env):
  # Two iterations as one compiled scan: the row's time is per iteration.
  row = uhc.bench_egokin(env, TINY, iterations=2, warmup=0, scan=True)
  _check_rates(row)
  assert row["scan"] and row["iterations"] == 2
  assert row["timed_from"] == 1 and len(row["iteration_times"]) == 1
  assert row["policy_steps_per_s"] == pytest.approx(4 / row["iteration_s"])


def test_brax_kwargs_match_egokin():
  kw = uhc.brax_train_kwargs(PPOConfig(num_envs=4096, unroll_length=12), 3)
  # One Brax training step = one egokin iteration: same samples, minibatches.
  assert kw["batch_size"] * kw["num_minibatches"] == 4096
  assert kw["num_timesteps"] == uhc.BRAX_EPOCHS * 3 * 4096 * 12
  assert kw["num_updates_per_batch"] == 10
  with pytest.raises(ValueError, match="divisible"):
    uhc.brax_train_kwargs(PPOConfig(num_envs=24, unroll_length=2), 1)


def test_brax_networks_start_as_egokin_s():
  """With init="egokin" Brax's policy starts as egokin's: orthogonal
  hidden layers of gain sqrt(2) (W^T W = 2 I) and a mean layer of gain
  0.01, so its initial mean actions are as small as egokin's; Brax's own
  LeCun init gives them ~80x larger (0.48 against 0.006 rms here)."""
  from brax.training.acme import running_statistics
  from egokin.commands.bench_uhc import BRAX_INITS
  from egokin.policies.networks import make_ppo_networks
  assert BRAX_INITS == uhc.BRAX_INITS
  cfg = PPOConfig(num_envs=4, unroll_length=2, num_minibatches=2,
                  policy_hidden_sizes=(64, 32), value_hidden_sizes=(16,))
  obs = jax.random.normal(jax.random.PRNGKey(1), (256, 40))

  def brax_mean(init):
    nets = uhc.brax_train_kwargs(cfg, 1, init=init)["network_factory"](
        40, 12, preprocess_observations_fn=running_statistics.normalize)
    params = nets.policy_network.init(jax.random.PRNGKey(0))
    stats = running_statistics.init_state(
        jax.ShapeDtypeStruct((40,), jnp.float32))
    out = nets.policy_network.apply(stats, params, obs)
    return params, out[0] if isinstance(out, tuple) else out  # (mean, std)

  params, mean = brax_mean("egokin")
  w0 = np.asarray(params["params"]["MLP_0"]["hidden_0"]["kernel"])
  np.testing.assert_allclose(w0 @ w0.T, 2.0 * np.eye(40), atol=1e-4)
  w_mean = np.asarray(params["params"]["Dense_0"]["kernel"])  # 32 x 12
  np.testing.assert_allclose(w_mean.T @ w_mean, 1e-4 * np.eye(12),
                             atol=1e-8)
  egokin = make_ppo_networks(40, 12, cfg)
  ours = egokin.policy_mean(egokin.init(jax.random.PRNGKey(0)), obs)
  rms = lambda x: float(jnp.sqrt(jnp.mean(jnp.square(x))))
  assert rms(mean) < 3 * rms(ours) and rms(ours) < 3 * rms(mean)
  assert rms(brax_mean("brax")[1]) > 20 * rms(mean)
  with pytest.raises(ValueError, match="init"):
    uhc.brax_train_kwargs(cfg, 1, init="lecun")


def test_physics_overrides():
  from egokin.commands.bench_uhc import imitation_config
  cfg = imitation_config(["iterations=1", "solver=CG", "ls_iterations=4"])
  assert (cfg.physics.iterations, cfg.physics.solver,
          cfg.physics.ls_iterations) == (1, "CG", 4)
  assert cfg.physics.n_substeps == 15
  assert imitation_config().physics == ImitationConfig().physics
  with pytest.raises(ValueError, match="unknown PhysicsOptions key"):
    imitation_config(["iteration=1"])
  with pytest.raises(ValueError, match="iterations"):
    imitation_config(["iterations=fast"])


@pytest.mark.slow
def test_bench_brax_row(env, tmp_path):
  row = uhc.bench_brax(env, TINY, iterations=1, split=True,
                       profile_dir=str(tmp_path / "prof"))
  # The traced epoch runs after the timed ones and is not among them.
  assert len(row["epoch_s"]) == uhc.BRAX_EPOCHS
  assert row["profile"]["epoch_s"] > 0
  assert row["profile"]["processes"]["/host:CPU"]["total_ms"] > 0
  assert row["trainer"] == "brax" and row["wrap"] == "egokin"
  assert row["timed_from"] == uhc.BRAX_EPOCHS  # 1 step an epoch, the last
  assert row["rollout_s"] > 0
  assert row["rest_s"] == pytest.approx(row["iteration_s"] - row["rollout_s"])
  _check_rates(row)
  assert row["total_s"] > row["compile_s"]
  # Only the first of the 3 epochs compiles (no recompilation on epoch 2).
  assert max(row["epoch_s"][1:]) < 0.1 * row["epoch_s"][0]


def test_median_seconds_warms_up_once_then_times_each_call():
  from egokin.bench import timing
  calls = []
  out = timing.median_seconds(lambda x: calls.append(x) or x, (3,), repeats=4)
  assert calls == [3] * 5  # one untimed warm-up, then 4 timed calls
  assert 0 <= out < 1.0
  calls.clear()  # compiled ahead of time: no warm-up
  timing.median_seconds(lambda x: calls.append(x) or x, (3,), repeats=2,
                        warmup=False)
  assert calls == [3] * 2


def test_profile_summary_by_hand():
  from egokin.bench import profile
  w = "solve_cuda_kernel_forward"  # a MuJoCo Warp kernel's name
  events = [
      {"ph": "M", "pid": 1, "name": "process_name",
       "args": {"name": "/device:GPU:0"}},
      {"ph": "X", "pid": 1, "name": "gemm", "ts": 0.0, "dur": 300.0},
      {"ph": "X", "pid": 1, "name": w, "ts": 500.0, "dur": 1500.0},
      # overlaps the Warp kernel by 200 us (another stream)
      {"ph": "X", "pid": 1, "name": "gemm", "ts": 1800.0, "dur": 400.0},
      {"ph": "X", "pid": 1, "name": "MemcpyD2D", "ts": 2300.0, "dur": 100.0},
      {"ph": "i", "pid": 1, "name": "marker"},  # not a complete event
      {"ph": "X", "pid": 7, "name": "python", "dur": 50.0},
  ]
  out = profile.summarize_events(events, top=1)
  gpu = out["/device:GPU:0"]
  assert gpu["total_ms"] == pytest.approx(2.3) and gpu["events"] == 4
  assert gpu["top"] == [{"name": w, "ms": 1.5, "count": 1}]
  # From 0 to 2,400 us; busy 300 + 1,500 + 200 (the overlap once) + 100.
  assert gpu["span_ms"] == pytest.approx(2.4)
  assert gpu["busy_ms"] == pytest.approx(2.1)
  assert gpu["idle_ms"] == pytest.approx(0.3)
  assert gpu["groups"] == pytest.approx({"memory": 0.1, "warp": 1.5,
                                         "xla": 0.7})
  # The idle 0.3 ms: 200 us after the first gemm, before the Warp kernel;
  # 100 us after the second gemm (it ends last), before the copy.
  assert gpu["gaps"] == [
      {"after": "gemm", "before": w, "ms": pytest.approx(0.2), "count": 1},
      {"after": "gemm", "before": "MemcpyD2D", "ms": pytest.approx(0.1),
       "count": 1}]
  assert out["pid 7"]["top"] == [{"name": "python", "ms": 0.05, "count": 1}]
  assert out["pid 7"]["span_ms"] == 0.0  # no timestamps: no span
  both = profile.summarize_events(events)["/device:GPU:0"]["top"]
  assert [e["name"] for e in both] == [w, "gemm", "MemcpyD2D"]
  assert both[1] == {"name": "gemm", "ms": 0.7, "count": 2}


def test_idle_gaps_group_by_the_events_around_them():
  from egokin.bench import profile
  # Two graph launches, each followed by a 50 us gap before a fusion; a
  # nested event inside the first does not end it; one 10 us gap elsewhere.
  spans = [(0.0, 100.0, "graph"), (20.0, 40.0, "inner"),
           (150.0, 160.0, "fusion"), (170.0, 270.0, "graph"),
           (320.0, 330.0, "fusion")]
  gaps = profile.idle_gaps(spans)
  assert gaps[0] == {"after": "graph", "before": "fusion",
                     "ms": pytest.approx(0.1), "count": 2}
  assert gaps[1] == {"after": "fusion", "before": "graph",
                     "ms": pytest.approx(0.01), "count": 1}
  assert profile.idle_gaps(spans, top=1) == gaps[:1]
  assert profile.idle_gaps([]) == []


def test_row_line_shows_the_traced_gpu_time():
  from egokin.commands.bench_uhc import _fmt_row
  row = {"trainer": "egokin", "envs": 16384, "policy_steps_per_s": 7e4,
         "physics_steps_per_s": 1.05e6, "iteration_s": 3.7,
         "compile_s": 40.0, "timed_from": 5,
         "profile": {"processes": {
             "/host:CPU": {"busy_ms": 9000.0, "idle_ms": 1.0},
             "/device:GPU:0": {"busy_ms": 3130.0, "idle_ms": 560.0}}}}
  line = _fmt_row(row)
  assert "from_it=5" in line
  assert line.endswith(" traced: gpu_busy=3.130s gpu_idle=0.560s")
  del row["profile"]
  assert "traced" not in _fmt_row(row)


def test_busy_time_counts_nested_spans_once():
  from egokin.bench import profile
  # [0, 10] holds [2, 5]; [8, 12] overlaps it; [20, 21] stands apart.
  spans = [(8.0, 12.0), (0.0, 10.0), (2.0, 5.0), (20.0, 21.0)]
  assert profile.busy_ms(spans) == pytest.approx(13.0 / 1e3)
  assert profile.busy_ms([]) == 0.0


def test_profile_names_a_folder_without_a_trace(tmp_path):
  from egokin.bench import profile
  with pytest.raises(FileNotFoundError, match=str(tmp_path)):
    profile.summarize(str(tmp_path))


def test_trace_events_load_from_either_form(tmp_path):
  """A Perfetto trace holds an object with "traceEvents", a Chrome one may
  be the bare list: both load to the same events, and the GPU process is
  found by name (or named as missing)."""
  import gzip
  import json
  from egokin.bench import profile
  events = [{"ph": "M", "pid": 1, "name": "process_name",
             "args": {"name": "/host:CPU"}},
            {"ph": "M", "pid": 7, "name": "process_name",
             "args": {"name": "/device:GPU:0"}},
            {"ph": "X", "pid": 7, "name": "k", "ts": 1.0, "dur": 2.0}]
  for name, data in (("a", {"traceEvents": events}), ("b", events)):
    with gzip.open(tmp_path / f"{name}.json.gz", "wt") as f:
      json.dump(data, f)
    assert profile.load_events(str(tmp_path / f"{name}.json.gz")) == events
  names = profile.process_names(events)
  assert names == {1: "/host:CPU", 7: "/device:GPU:0"}
  assert profile.gpu_process(names) == 7
  with pytest.raises(ValueError, match=r"here: no GPU process .*host:CPU"):
    profile.gpu_process({1: "/host:CPU"}, "here")


def test_solver_loops_by_hand():
  """Two physics steps with a period of 2: the first enters the solver's
  while node and waits 500 us before its pass (one more conditional after
  `_solve_done`); the second enters and goes on after 10 us, on another
  stream."""
  from egokin.bench import profile
  k = "_kinematics_branch_ab_cuda_kernel_forward"
  fill, cond = "void memtile_value_kernel<int>(int*)", \
      "set_conditional_if_handle_kernel"
  done, body = "_solve_done_cd_cuda_kernel_forward", "mul_m_kernel"
  meta = [{"ph": "M", "pid": 1, "name": "process_name",
           "args": {"name": "/device:GPU:0"}},
          {"ph": "M", "pid": 1, "tid": 9, "name": "thread_name",
           "args": {"name": "Stream #9"}},
          {"ph": "M", "pid": 2, "name": "process_name",
           "args": {"name": "/host:CPU"}}]

  def x(name, ts, dur=1.0, tid=7, launch="1"):
    return {"ph": "X", "pid": 1, "tid": tid, "name": name, "ts": ts,
            "dur": dur, "args": {"correlation_id": launch}}
  events = meta + [
      x(k, 0.0), x(fill, 10.0), x(cond, 20.0), x(body, 521.0),
      x(done, 530.0), x(cond, 540.0),
      x(k, 600.0), x(fill, 610.0), x(cond, 620.0),
      x(body, 631.0, tid=9, launch="2"),
      {"ph": "X", "pid": 2, "tid": 1, "name": cond, "ts": 0.0, "dur": 1.0}]
  out = profile.solver_loops(events, period=2)
  assert out["steps"] == 2 and out["entries"] == 2
  assert out["passes_per_step"] == pytest.approx(0.5)
  assert out["entry_gap_us"]["over_200"] == 1
  assert out["entry_gap_us"]["mean"] == pytest.approx(255.0)
  assert out["entry_gap_by_substep_us"] == pytest.approx([500.0, 10.0])
  assert out["body_streams"] == {"7": 1, "Stream #9": 1}
  assert out["same_launch"] == 1  # the second step's body: another launch
  with pytest.raises(ValueError, match="no GPU process"):
    profile.solver_loops(meta[2:])
