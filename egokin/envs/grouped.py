"""Grouped imitation envs: one MJX model per object group, one batched env.

MJX evaluates every candidate geom pair at every step and sizes its
constraint solver by the candidate contacts, so one model holding the
humanoid and all four objects costs every env the contacts of every object
(docs/MODEL.md "Contact sets"), although a clip interacts with one object at
most. `GroupedImitationEnv` partitions the library's clips by their object
class (`library.obj_class`, -1 = none) into groups, builds one
`ImitationEnv` per group over `library.subset(clip_ids)` with only that
group's objects (its own scene and MJX model) and gives each group a fixed
share of the envs, in proportion to its start slots.

It is a *batched* env (`batched = True`, see `egokin.envs.base`): `reset`
and `step` take the whole batch, (num_envs, ...), and vmap each group's env
over its slice. The `State` it returns has `data` = a tuple of the groups'
batched MJX data and every other leaf (obs, reward, done, metrics, info)
concatenated over the groups in group order: envs [0, n_0) are group 0's,
[n_0, n_0 + n_1) group 1's, and so on. `info['clip']` holds clip indices of
the ORIGINAL library and `info['start_slot']` global slots: the groups'
slots concatenated in group order (`num_starts` = their sum), so the
trainer's adaptive sampler sees one slot list; each group draws its starts
from its slice of the logits (a softmax within the group, as its env count
is fixed).

The bookkeeping (which envs, slots and clips belong to which group, and the
local <-> global conversions) is `GroupLayout`, pure numpy / jnp with no
MJX, so it is tested without compiling a simulator.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from egokin import physics
from egokin.envs.base import State
from egokin.envs.imitation import ImitationConfig, ImitationEnv
from egokin.model import objects as objs
from egokin.motion.library import MotionLibrary

_CLASS_NAME = {o.class_id: name for name, o in objs.OBJECTS.items()}


def partition_clips(obj_class: np.ndarray, objects: Sequence[str],
                    groups: Sequence[Sequence[str]] | None = None
                    ) -> list[tuple[tuple[str, ...], np.ndarray]]:
  """Groups of clips and the objects each group's model holds.

  Args:
    obj_class: (N,) int object class of each clip (-1 = none).
    objects: the objects the env may place (`ImitationConfig.objects`); a
      clip whose object is not among them is played without it, as the
      single-model env does, so it counts as a clip without object.
    groups: the object sets of the groups, e.g. [(), ("chair", "platform")];
      None: () followed by one group per object, in the order of `objects`.
      A clip with an object goes to the first group holding it; a clip
      without one to the first group with the fewest objects.
  Returns:
    [(objects of the group, (n_g,) int32 clip indices ascending), ...] in
    group order; groups without clips are left out.
  """
  obj_class = np.asarray(obj_class, np.int64).reshape(-1)
  objects = tuple(objects)
  if groups is None:
    groups = [()] + [(o,) for o in objects]
  groups = [tuple(g) for g in groups]
  for g in groups:
    bad = [o for o in g if o not in objects]
    if bad:
      raise ValueError(f"groups: {bad} not among the env's objects {objects}")
  if not groups:
    raise ValueError("groups: expected at least one object set")
  plain = min(range(len(groups)), key=lambda i: len(groups[i]))
  owner = np.empty(obj_class.shape[0], np.int64)
  for i, c in enumerate(obj_class):
    name = _CLASS_NAME.get(int(c))
    if name is None or name not in objects:
      owner[i] = plain
      continue
    holding = [k for k, g in enumerate(groups) if name in g]
    if not holding:
      raise ValueError(f"groups: clip {i} needs the {name!r}, which no group "
                       f"holds (groups {groups})")
    owner[i] = holding[0]
  return [(g, np.flatnonzero(owner == k).astype(np.int32))
          for k, g in enumerate(groups) if np.any(owner == k)]


def split_envs(num_slots: Sequence[int], num_envs: int) -> np.ndarray:
  """(G,) int env counts summing to `num_envs`, in proportion to the groups'
  start slots, at least 1 each.

  Largest-remainder apportionment of the quotas q_g = num_envs * s_g / S
  (ties: the lower group index), then counts below 1 are raised to 1 by
  taking envs from the group furthest above its quota. Deterministic.
  """
  s = np.asarray(num_slots, np.float64)
  if s.ndim != 1 or s.size == 0 or np.any(s <= 0):
    raise ValueError(f"split_envs: expected positive slot counts, got "
                     f"{list(num_slots)}")
  if num_envs < s.size:
    raise ValueError(f"num_envs = {num_envs} is less than the {s.size} "
                     "groups (each needs at least one env)")
  quota = num_envs * s / s.sum()
  n = np.floor(quota).astype(np.int64)
  for g in np.argsort(-(quota - n), kind="stable")[:num_envs - n.sum()]:
    n[g] += 1
  while np.any(n < 1):
    n[int(np.argmax(np.where(n > 1, n - quota, -np.inf)))] -= 1
    n[int(np.argmax(n < 1))] += 1
  return n


@dataclasses.dataclass(frozen=True)
class GroupLayout:
  """Which envs, start slots and clips of the whole batch are each group's.

  env_counts / slot_counts: (G,) int; clip_ids: per group, (n_g,) int32
  clip indices of the original library. Static (numpy), resolved at build
  time; the methods are pure and jit-safe.
  """

  env_counts: tuple[int, ...]
  slot_counts: tuple[int, ...]
  clip_ids: tuple[np.ndarray, ...]

  @property
  def num_groups(self) -> int:
    return len(self.env_counts)

  @property
  def num_envs(self) -> int:
    return int(sum(self.env_counts))

  @property
  def num_starts(self) -> int:
    return int(sum(self.slot_counts))

  def env_slice(self, g: int) -> slice:
    start = int(sum(self.env_counts[:g]))
    return slice(start, start + self.env_counts[g])

  def slot_offset(self, g: int) -> int:
    return int(sum(self.slot_counts[:g]))

  def logits(self, sample_logits, g: int):
    """Group g's (slot_counts[g],) slice of the global logits (or None)."""
    if sample_logits is None:
      return None
    o = self.slot_offset(g)
    return sample_logits[o:o + self.slot_counts[g]]

  def local_clip(self) -> np.ndarray:
    """(N,) int32: each clip's index inside its group's library."""
    n = sum(c.size for c in self.clip_ids)
    out = np.full(n, -1, np.int32)
    for c in self.clip_ids:
      out[c] = np.arange(c.size, dtype=np.int32)
    return out

  def split(self, state: State) -> list[State]:
    """The whole batch's state -> per group a batched state in the group's
    own terms (clip and slot indices of its library)."""
    local_clip = jnp.asarray(self.local_clip())
    out = []
    for g in range(self.num_groups):
      sl = self.env_slice(g)
      take = lambda x, sl=sl: x[sl]  # noqa: E731
      info = jax.tree.map(take, state.info)
      info["clip"] = local_clip[info["clip"]]
      if "start_slot" in info:
        info["start_slot"] = info["start_slot"] - self.slot_offset(g)
      out.append(State(data=state.data[g], obs=take(state.obs),
                       reward=take(state.reward), done=take(state.done),
                       metrics=jax.tree.map(take, state.metrics), info=info))
    return out

  def join(self, states: Sequence[State]) -> State:
    """Per-group states (group terms) -> the whole batch's state (global
    clip and slot indices, leaves concatenated in group order)."""
    infos = []
    for g, s in enumerate(states):
      info = dict(s.info)
      info["clip"] = jnp.asarray(self.clip_ids[g])[info["clip"]]
      if "start_slot" in info:
        info["start_slot"] = info["start_slot"] + self.slot_offset(g)
      infos.append(info)
    cat = lambda *xs: jnp.concatenate(xs, axis=0)  # noqa: E731
    return State(data=tuple(s.data for s in states),
                 obs=cat(*[s.obs for s in states]),
                 reward=cat(*[s.reward for s in states]),
                 done=cat(*[s.done for s in states]),
                 metrics=jax.tree.map(cat, *[s.metrics for s in states]),
                 info=jax.tree.map(cat, *infos))


class GroupedImitationEnv:
  """The UHC env as one ImitationEnv (one MJX model) per object group.

  See the module docstring. Attributes: `envs` (the groups' ImitationEnvs),
  `group_objects` (each group's objects), `layout` (`GroupLayout`: env
  counts = the num_envs split, slot counts, clip ids), `env_counts`,
  `num_envs`, `num_starts`, `observation_size`, `action_size`, `library`
  (the whole library), `cfg`.
  """

  batched = True

  def __init__(self, library: MotionLibrary,
               config: ImitationConfig = ImitationConfig(),
               num_envs: int = 2048,
               groups: Sequence[Sequence[str]] | None = None):
    self.cfg = config
    self.library = library
    parts = partition_clips(np.asarray(library.obj_class), config.objects,
                            groups)
    self.group_objects = tuple(o for o, _ in parts)
    self.envs = tuple(
        ImitationEnv(library.subset(idx),
                     dataclasses.replace(config, objects=o))
        for o, idx in parts)
    sizes = {e.observation_size for e in self.envs}
    if len(sizes) != 1:  # the observation has no object part
      raise ValueError(f"groups disagree on the observation size: {sizes}")
    self.observation_size = sizes.pop()
    self.action_size = self.envs[0].action_size
    self._clip_ids = tuple(idx for _, idx in parts)
    self._set_num_envs(num_envs)

  def _set_num_envs(self, num_envs: int) -> None:
    slots = tuple(e.num_starts for e in self.envs)
    self.layout = GroupLayout(
        env_counts=tuple(int(n) for n in split_envs(slots, int(num_envs))),
        slot_counts=slots, clip_ids=self._clip_ids)
    self.env_counts = self.layout.env_counts
    self.num_envs = self.layout.num_envs
    self.num_starts = self.layout.num_starts

  def with_num_envs(self, num_envs: int) -> "GroupedImitationEnv":
    """The same groups (models shared, nothing rebuilt) over `num_envs`
    envs, e.g. for evaluation with another batch size."""
    other = copy.copy(self)
    other._set_num_envs(num_envs)  # pylint: disable=protected-access
    return other

  def _check_batch(self, name: str, x) -> None:
    if x.shape[0] != self.num_envs:
      raise ValueError(f"GroupedImitationEnv: {name} has {x.shape[0]} rows, "
                       f"expected num_envs = {self.num_envs} (shape "
                       f"{tuple(x.shape)})")

  def reset(self, keys: jax.Array, sample_logits=None) -> State:
    """keys (num_envs, 2) -> the batch's State; sample_logits (num_starts,)
    or None (uniform within each group)."""
    self._check_batch("keys", keys)
    states = []
    for g, env in enumerate(self.envs):
      physics.check_env_batch(env, self.env_counts[g])
      states.append(jax.vmap(env.reset, in_axes=(0, None))(
          keys[self.layout.env_slice(g)], self.layout.logits(sample_logits, g)))
    return self.layout.join(states)

  def step(self, state: State, actions: jnp.ndarray,
           sample_logits=None) -> State:
    """state (num_envs,), actions (num_envs, action_size) -> next State."""
    self._check_batch("actions", actions)
    states = []
    for g, (env, s) in enumerate(zip(self.envs, self.layout.split(state))):
      states.append(jax.vmap(env.step, in_axes=(0, 0, None))(
          s, actions[self.layout.env_slice(g)],
          self.layout.logits(sample_logits, g)))
    return self.layout.join(states)

  def save_state(self, state: State) -> dict:
    """{'group<g>': the group's batched `ImitationEnv.save_state` plus its
    'obs'} (group clip / slot indices). The observation is stored, not
    recomputed: an eager recomputation may differ from the jitted step's in
    the last bits, and a resumed run should continue bit-identically."""
    return {f"group{g}": dict(jax.vmap(env.save_state)(s), obs=s.obs)
            for g, (env, s) in enumerate(zip(self.envs,
                                             self.layout.split(state)))}

  def load_state(self, saved: dict) -> State:
    states = []
    for g, env in enumerate(self.envs):
      rest = dict(saved[f"group{g}"])
      obs = rest.pop("obs")
      states.append(jax.vmap(env.load_state)(rest).replace(obs=obs))
    return self.layout.join(states)
