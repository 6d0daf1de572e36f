"""Orbax checkpoints of a `TrainState` plus its config, and clean stops.

Layout: DIR/ckpt_<iteration>/{state, config} (orbax `CheckpointManager`, step
prefix 'ckpt'); orbax writes each step into a temporary folder and renames it
when complete, so a crash never leaves a half-written `ckpt_<i>`. The config
item is the `PPOConfig` as JSON. The env state is stored through
`env.save_state` (vmapped over envs; called once on the whole batch for a
batched env, `env.batched`) when the env has it, and rebuilt with
`env.load_state`; otherwise the whole batched `State` is stored.
`restore_latest_fields` reads only some fields of a state (a warm start's
params and normaliser), so the rest may come from another env or config.

`StopRequest` turns SIGINT / SIGTERM into a flag the host loop polls, so it
can write a checkpoint and return; a second signal raises KeyboardInterrupt.

`saved_abstract(item_dir)` gives what every restore without a template (a
run's params read for export or evaluation) passes to orbax: the saved
arrays' shapes and dtypes on this process's first device, so a checkpoint
written on a GPU restores on a CPU (orbax would otherwise put each array
back on the device it was saved from, and fail where there is none).
"""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

import jax
import orbax.checkpoint as ocp
from etils import epath

from egokin.envs.base import is_batched, supports_save_state

STEP_PREFIX = "ckpt"


def saved_abstract(item_dir: str | os.PathLike):
  """The saved tree of an orbax item directory (e.g. ckpt_<i>/state) as
  `jax.ShapeDtypeStruct`s on this process's first local device, read from
  its metadata (no arrays loaded)."""
  handler = ocp.StandardCheckpointHandler()
  try:
    tree = handler.metadata(epath.Path(item_dir)).tree
  finally:
    handler.close()
  here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
  return jax.tree.map(
      lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=here), tree,
      is_leaf=lambda m: hasattr(m, "shape") and hasattr(m, "dtype"))


def _batch_fn(env, fn):
  return fn if is_batched(env) else jax.vmap(fn)


def _to_saved(ts, env):
  if env is not None and supports_save_state(env):
    return ts.replace(
        env_state=_batch_fn(env, env.save_state)(ts.env_state))
  return ts


def _from_saved(saved, env):
  if env is not None and supports_save_state(env):
    return saved.replace(
        env_state=_batch_fn(env, env.load_state)(saved.env_state))
  return saved


def _path_name(path) -> str:
  """'params/policy/params/Dense_0/kernel' of a key path (dicts, dataclass
  fields, sequences)."""
  names = (getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))
           for k in path)
  return "/".join(str(n) for n in names)


def _leaf_shapes(tree) -> dict[str, tuple[int, ...]]:
  leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
  return {_path_name(p): tuple(x.shape) for p, x in leaves}


def _shape_mismatches(saved: dict, wanted: dict) -> list[str]:
  """Lines naming each leaf path whose saved and wanted shapes differ, or
  that only one of the two trees has."""
  out = []
  for name in sorted(set(saved) | set(wanted)):
    s, w = saved.get(name), wanted.get(name)
    if s is None:
      out.append(f"{name} {w} is not in the checkpoint")
    elif w is None:
      out.append(f"{name} {s} of the checkpoint is not in this run")
    elif s != w:
      out.append(f"{name} is {s} in the checkpoint, {w} in this run")
  return out


class Checkpointer:
  """Saves / restores TrainStates in `directory`, keeping `max_to_keep`."""

  def __init__(self, directory: str, max_to_keep: int | None = 3, env=None,
               read_only: bool = False):
    self.directory = os.path.abspath(directory)
    self.env = env
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, step_prefix=STEP_PREFIX,
        enable_async_checkpointing=False, read_only=read_only,
        create=not read_only, save_interval_steps=0 if read_only else 1)
    self._manager = ocp.CheckpointManager(
        self.directory, options=options, item_names=("state", "config"))

  def latest_step(self) -> int | None:
    return self._manager.latest_step()

  def all_steps(self) -> list[int]:
    return list(self._manager.all_steps())

  def save(self, ts, cfg) -> bool:
    """Saves `ts` under its iteration; False if that step already exists."""
    step = int(ts.iteration)
    if step in self._manager.all_steps():
      return False
    self._manager.save(step, args=ocp.args.Composite(
        state=ocp.args.StandardSave(_to_saved(ts, self.env)),
        config=ocp.args.JsonSave(cfg.to_dict())))
    self._manager.wait_until_finished()
    return True

  def restore(self, step: int, template) -> tuple[Any, dict]:
    """(TrainState, config dict) of `step`; `template` gives the structure
    (a TrainState built from the same env and config, e.g. a fresh one)."""
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct,
                            _to_saved(template, self.env))
    out = self._manager.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract),
        config=ocp.args.JsonRestore()))
    return _from_saved(out.state, self.env), dict(out.config)

  def restore_raw(self, step: int) -> tuple[Any, dict]:
    """(state pytree, config dict) of `step` without a template: the arrays
    as saved (nested dicts, no TrainState structure), e.g. to read a run's
    params without rebuilding its env and optimizer."""
    out = self._manager.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(saved_abstract(self.item_dir(step))),
        config=ocp.args.JsonRestore()))
    return out.state, dict(out.config)

  def item_dir(self, step: int, item: str = "state") -> str:
    """DIR/ckpt_<step>/<item>: where orbax wrote that item."""
    return os.path.join(self.directory, f"{STEP_PREFIX}_{step}", item)

  def saved_shapes(self, step: int) -> dict[str, tuple[int, ...]]:
    """{'params/policy/params/Dense_0/kernel': shape, ...}: every array of
    the saved state of `step`, read from its metadata (no arrays loaded)."""
    return _leaf_shapes(saved_abstract(self.item_dir(step)))

  def restore_fields(self, step: int, template: dict) -> dict:
    """{field: subtree} of `step`: only the saved state's top-level fields
    named in `template` ({field: that field of a template TrainState, e.g. a
    fresh one}), restored into the template's structure. The other fields
    (env states, sampler, optimiser) are not read, so they may come from
    another env or config. Raises ValueError naming the directory, each
    parameter path and both shapes when the saved fields' trees or leaf
    shapes differ from the template's."""
    saved = {k: v for k, v in self.saved_shapes(step).items()
             if k.split("/", 1)[0] in template}
    bad = _shape_mismatches(saved, _leaf_shapes(template))
    if bad:
      raise ValueError(f"{self.directory} (ckpt_{step}) does not fit this "
                       "run's networks / observations: " + "; ".join(bad))
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
    out = self._manager.restore(step, args=ocp.args.Composite(
        state=ocp.args.PyTreeRestore(
            item=abstract, partial_restore=True,
            restore_args=ocp.checkpoint_utils.construct_restore_args(
                abstract))))
    return dict(out.state)

  def close(self) -> None:
    self._manager.close()


def restore_latest(directory: str, template, env=None):
  """(TrainState, config dict) of the newest checkpoint in `directory`, or
  None when there is none."""
  if not os.path.isdir(directory):
    return None
  ckpt = Checkpointer(directory, max_to_keep=None, env=env, read_only=True)
  try:
    step = ckpt.latest_step()
    return None if step is None else ckpt.restore(step, template)
  finally:
    ckpt.close()


def restore_latest_fields(directory: str, template: dict):
  """({field: subtree}, step) of the newest checkpoint in `directory`, or
  None when there is none; see `Checkpointer.restore_fields`."""
  if not os.path.isdir(directory):
    return None
  ckpt = Checkpointer(directory, max_to_keep=None, read_only=True)
  try:
    step = ckpt.latest_step()
    return None if step is None else (ckpt.restore_fields(step, template),
                                      step)
  finally:
    ckpt.close()


class StopRequest:
  """Context manager: SIGINT / SIGTERM set `requested` instead of killing.

  The previous handlers come back on exit. A second signal while a stop is
  pending restores them and raises KeyboardInterrupt (a way out if the loop
  hangs). Outside the main thread (where handlers cannot be set) it does
  nothing.
  """

  def __init__(self, signals=(signal.SIGINT, signal.SIGTERM)):
    self.signals = tuple(signals)
    self.requested = False
    self.signum: int | None = None
    self._previous: dict[int, Any] = {}

  def _handle(self, signum, frame):
    if self.requested:
      self._restore()
      raise KeyboardInterrupt(f"second signal {signum}: stopping now")
    self.requested, self.signum = True, signum

  def _restore(self):
    for s, h in self._previous.items():
      signal.signal(s, h)
    self._previous = {}

  def __enter__(self) -> "StopRequest":
    if threading.current_thread() is threading.main_thread():
      for s in self.signals:
        self._previous[s] = signal.signal(s, self._handle)
    return self

  def __exit__(self, *exc) -> None:
    self._restore()
