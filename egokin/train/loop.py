"""The host loop: build, restore or warm-start a TrainState, run jitted
iterations, log through one `progress_fn(iteration, metrics)`, checkpoint,
stop cleanly.

The loop only moves metrics to the host, evaluates, logs and checkpoints; all
training work is in the jitted `train_step` (`egokin.train.ppo`).
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from egokin.io import atomic_write_json
from egokin.train.checkpoint import (Checkpointer, StopRequest,
                                     restore_latest, restore_latest_fields)
from egokin.train.config import PPOConfig
from egokin.train.ppo import (TrainState, distinct_buffers, make_eval,
                              make_optimizer, make_train_state,
                              make_train_step)

ProgressFn = Callable[[int, dict], None]

# A warm start (`init`) takes these TrainState fields from its checkpoint.
INIT_FIELDS = ("params", "normaliser")
INIT_FILE = "init.json"


class DefaultProgress:
  """tqdm bar + TensorBoard scalars (tensorboardX) + DIR/metrics.jsonl."""

  def __init__(self, out_dir: str, total: int, initial: int = 0):
    from tensorboardX import SummaryWriter
    from tqdm.auto import tqdm
    self._bar = tqdm(total=total, initial=initial, desc="ppo", unit="it")
    self._writer = SummaryWriter(os.path.join(out_dir, "tb"))
    self._jsonl = open(os.path.join(out_dir, "metrics.jsonl"), "a",
                       encoding="utf-8")

  def __call__(self, iteration: int, metrics: dict) -> None:
    for k, v in metrics.items():
      self._writer.add_scalar(k, v, iteration)
    row = {"iteration": iteration,
           **{k: (None if math.isnan(v) else v) for k, v in metrics.items()}}
    self._jsonl.write(json.dumps(row) + "\n")
    self._jsonl.flush()
    self._bar.set_postfix(ret=f"{metrics.get('episode/return', math.nan):.3g}",
                          refresh=False)
    self._bar.update(1)

  def note(self, text: str) -> None:
    """One line above the bar."""
    self._bar.write(text)

  def close(self) -> None:
    self._bar.close()
    self._writer.close()
    self._jsonl.close()


def _to_host(metrics: dict) -> dict[str, float]:
  return {k: float(v) for k, v in jax.device_get(metrics).items()}


def check_start(resume, init) -> None:
  """Refuses a resume together with a warm start (they start differently)."""
  if resume and init:
    raise ValueError(f"init ({init}) starts a fresh run from another run's "
                     f"params; resume ({resume}) continues a run: pass one")


def _warm_start(fresh: TrainState, cfg: PPOConfig, init: str):
  """(state, (step, fields)): `fresh` with the policy / value params and
  observation normaliser of the newest checkpoint in `init` (restored into
  `fresh`'s own fields, so the shapes must match) and its optimiser state
  initialised anew for them; iteration, sampler, env states and RNG stay
  `fresh`'s. `init` may also be a shipped controller (`egokin export uhc`:
  uhc.json + uhc.npz): its policy weights and normaliser, a fresh value
  network."""
  if os.path.isfile(os.path.join(init, "uhc.json")):
    return _warm_start_from_export(fresh, cfg, init)
  restored = restore_latest_fields(
      init, {k: getattr(fresh, k) for k in INIT_FIELDS})
  if restored is None:
    raise FileNotFoundError(f"no checkpoint to initialise from in {init}")
  fields, step = restored
  return fresh.replace(**fields, opt_state=make_optimizer(cfg).init(
      fields["params"])), (step, list(INIT_FIELDS))


def _warm_start_from_export(fresh: TrainState, cfg: PPOConfig, init: str):
  from egokin.policies.uhc import load_uhc  # pylint: disable=import-outside-toplevel
  shipped = load_uhc(init)
  where = os.path.join(init, "uhc.npz")
  want = {"params/policy": jax.tree.map(np.shape, fresh.params["policy"]),
          "normaliser/mean": np.shape(fresh.normaliser.mean)}
  got = {"params/policy": jax.tree.map(np.shape, shipped.params),
         "normaliser/mean": np.shape(shipped.normaliser.mean)}
  for key, shape in want.items():
    if got[key] != shape:
      raise ValueError(f"{where}: {key} has shapes {got[key]}, this run "
                       f"expects {shape} (ppo.policy_hidden_sizes "
                       f"{list(cfg.policy_hidden_sizes)}, the env's "
                       f"observation size); the controller has "
                       f"{list(shipped.hidden_sizes)}")
  cast = lambda new, old: jnp.asarray(new, old.dtype)  # noqa: E731
  params = {**fresh.params,
            "policy": jax.tree.map(cast, shipped.params,
                                   fresh.params["policy"])}
  normaliser = jax.tree.map(cast, shipped.normaliser, fresh.normaliser)
  step = int(shipped.provenance.get("iteration") or json.loads(
      shipped.provenance.get("provenance", "{}")).get("iteration", 0))
  return fresh.replace(params=params, normaliser=normaliser,
                       opt_state=make_optimizer(cfg).init(params)), \
      (step, ["params/policy", "normaliser"])


def _initial_state(env, cfg, out_dir: str, resume, ckpt, make_state=None,
                   init=None):
  """(state, (the init checkpoint's step, the fields copied) or None)."""
  # Fresh and restored states are both committed to one device: orbax
  # restores committed arrays, and jit compiles committed and uncommitted
  # inputs separately.
  device = jax.local_devices()[0]
  fresh = (make_state() if make_state is not None
           else make_train_state(jax.random.PRNGKey(cfg.seed), env, cfg))
  if not resume:
    if ckpt.latest_step() is not None:
      raise FileExistsError(
          f"{out_dir} already holds checkpoints (latest ckpt_"
          f"{ckpt.latest_step()}); pass resume=True to continue from them or "
          f"choose another out_dir")
    copied = None
    if init:
      fresh, copied = _warm_start(fresh, cfg, str(init))
    return jax.device_put(fresh, device), copied
  source = out_dir if resume is True else str(resume)
  restored = restore_latest(source, fresh, env)
  if restored is None:
    raise FileNotFoundError(f"no checkpoint to resume from in {source}")
  ts, saved = restored
  changed = {k: (v, cfg.to_dict()[k]) for k, v in saved.items()
             if cfg.to_dict().get(k) != v}
  if changed:
    warnings.warn(f"resuming with a config that differs from the saved one "
                  f"(saved, now): {changed}")
  return jax.device_put(ts, device), None


def _record_init(out_dir: str, init: str, copied, progress_fn) -> None:
  """out_dir/init.json ({source, step, fields}) and one progress line;
  `copied`: `_warm_start`'s (step, fields)."""
  step, fields = copied
  source = os.path.abspath(init)
  atomic_write_json(os.path.join(out_dir, INIT_FILE),
                    {"source": source, "step": step, "fields": fields})
  note = getattr(progress_fn, "note", print)
  what = ("policy / value params and observation normaliser"
          if fields == list(INIT_FIELDS) else
          "policy params and observation normaliser (value network fresh)")
  note(f"init: {what} from {source} (ckpt_{step}); iteration, optimiser, "
       f"sampler and RNG fresh")


def train(env, cfg: PPOConfig, out_dir: str, resume: bool | str | None = None,
          progress_fn: ProgressFn | None = None,
          train_step: Callable | None = None,
          make_state: Callable[[], object] | None = None,
          init: str | None = None,
          evaluate_fn: Callable[[object, jax.Array], dict] | None = None,
          ) -> tuple[TrainState, list[tuple[int, dict]]]:
  """Trains until cfg.total_iterations iterations are done.

  Args:
    env: the env (`egokin.envs.Env`).
    cfg: the run's config; written to out_dir/config.json and into every
      checkpoint.
    out_dir: checkpoints (ckpt_<iteration>/), config.json and, with the
      default progress, tb/ and metrics.jsonl.
    resume: None / False: start fresh (refuses a dir with checkpoints); True:
      continue from the newest checkpoint in out_dir; a path: continue from
      the newest checkpoint there (new checkpoints go to out_dir).
    progress_fn: called as progress_fn(iteration, metrics) after every
      iteration, `iteration` counting iterations done (1-based) and metrics
      host floats. Default: `DefaultProgress`.
    train_step: a prebuilt `make_train_step(env, cfg)` (to share one
      compilation between runs); built here when None, donating its state
      (`make_train_step(..., donate=True)`).
    make_state: builds the fresh state (also the template a checkpoint is
      restored into) for trainers other than the UHC's PPO (e.g.
      `egokin.train.kinpoly_dyna`); default `make_train_state(key, env,
      cfg)`. Such a cfg needs total_iterations, checkpoint_every,
      keep_checkpoints, eval_every, seed and to_dict().
    evaluate_fn: (state, key) -> metrics, run after every
      cfg.eval_every-th iteration (its metrics join that iteration's);
      default the PPO policy's evaluation (`ppo.make_eval(env, cfg)`).
      Trainers with their own state (`make_state`) pass theirs (e.g.
      `kinpoly_dyna.make_holdout_eval`).
    init: a warm start: a run directory whose newest checkpoint (of this
      trainer, any env or config with the same network and observation
      shapes) gives the policy / value params and the observation
      normaliser of an otherwise fresh run (iteration 0, optimiser state
      initialised for those params, fresh sampler, env states and RNG from
      cfg.seed); recorded in out_dir/init.json ({source, step, fields}).
      Not with `resume` or `make_state`; a mismatched shape raises
      ValueError naming the parameter and both shapes.
  Returns:
    (final TrainState, [(iteration, metrics), ...] of the iterations run
    here). A SIGINT / SIGTERM stops after the current iteration with a
    checkpoint.
  """
  check_start(resume, init)
  if init and make_state is not None:
    raise ValueError("init copies the PPO TrainState's params and normaliser;"
                     " it does not apply to a custom make_state")
  os.makedirs(out_dir, exist_ok=True)
  ckpt = Checkpointer(out_dir, cfg.keep_checkpoints, env)
  own_progress = progress_fn is None
  try:
    ts, copied = _initial_state(env, cfg, out_dir, resume, ckpt,
                                make_state, init)
    atomic_write_json(os.path.join(out_dir, "config.json"), cfg.to_dict())
    if train_step is None:
      # Donating (as Brax's PPO does): the new state takes the old one's
      # buffers, so the env states are not held twice on the device.
      step = make_train_step(env, cfg, donate=True)
      ts = distinct_buffers(ts)
    else:
      step = train_step
    if evaluate_fn is None and cfg.eval_every:
      ppo_eval = make_eval(env, cfg)
      evaluate_fn = lambda ts, k: ppo_eval(ts.params, ts.normaliser, k)  # noqa: E731
    evaluate = evaluate_fn if cfg.eval_every else None
    eval_key = jax.random.PRNGKey(cfg.seed + 1)
    if own_progress:
      progress_fn = DefaultProgress(out_dir, cfg.total_iterations,
                                    int(ts.iteration))
    if copied is not None:
      _record_init(out_dir, str(init), copied, progress_fn)
    history = []
    with StopRequest() as stop:
      t_last = time.perf_counter()
      while int(ts.iteration) < cfg.total_iterations:
        ts, metrics = step(ts)
        it = int(ts.iteration)
        now = time.perf_counter()
        # Host wall time of the iteration (the first one includes compiling).
        metrics = dict(metrics, **{
            "time/iteration_s": now - t_last,
            "time/policy_steps_per_s": cfg.batch_size / (now - t_last)})
        t_last = now
        if evaluate is not None and it % cfg.eval_every == 0:
          metrics = dict(metrics, **evaluate(
              ts, jax.random.fold_in(eval_key, it)))
        metrics = _to_host(metrics)
        history.append((it, metrics))
        progress_fn(it, metrics)
        if it % cfg.checkpoint_every == 0 or stop.requested:
          ckpt.save(ts, cfg)
        if stop.requested:
          break
        t_last = time.perf_counter()  # not counting logs and checkpoints
      ckpt.save(ts, cfg)
  finally:
    ckpt.close()
    if own_progress and isinstance(progress_fn, DefaultProgress):
      progress_fn.close()
  return ts, history


def history_array(history: list[tuple[int, dict]], key: str) -> np.ndarray:
  """One metric over the iterations of a history, as a float array."""
  return np.array([m[key] for _, m in history], dtype=np.float64)
