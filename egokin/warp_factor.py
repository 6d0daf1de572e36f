"""A fused sparse LDL factor of the mass matrix for MuJoCo Warp.

MuJoCo Warp factors a kinematic tree too large for its dense tiles (the
humanoid: one tree of 75 dofs, above `types.M_BLOCK_DENSE_MAX` = 64) by
sparse LDL, one kernel launch per tree depth (`smooth._qLD_acc`, 29 levels),
each update of a row an `atomic_sub` from every descendant dof at once. With
`implicitfast` it factors twice a physics step (M, then M minus the damping
derivative), so 58 launches; in the 2026-12-25 H100 profile that kernel took
1,584 of an iteration's 3,130 GPU ms (docs/BENCHMARKS.md).

This module computes the same factor in one launch per factorization: one
thread block per world walks the levels in MuJoCo's order (deepest rows
first) with a barrier between them, and within a level each thread owns
target entries of the factor and sums its descendants' contributions, so no
two threads write one address and no atomics are needed. Per level (rows
`i` at depth `D`, every descendant dof `k` of each):

  1. L[k, i] /= L[k, k]                                 (the multipliers)
  2. L[i, j] -= sum_k L[k, j] * L[k, i]    for ancestors j of i,
     L[i, i] -= sum_k L[k, i]^2 * L[k, k]               (the diagonal)

which is MuJoCo's `mj_factorI` (and MuJoCo Warp's `_qLD_acc`) regrouped by
the entry written: the same products, summed in another order. The result
is in MuJoCo's own layout (the CSR of `M_rowadr` / `M_rownnz`, reciprocal
diagonal in `D`), checked against C MuJoCo's `mj_factorM` in
tests/test_warp_factor.py.

`install(mx, m)` registers a Warp model's tree and routes MuJoCo Warp's
`smooth._factor_i_sparse` (used for M, for the implicit integrator's qH, and
by `factor_solve_i`) through `factor_i_sparse`, which runs the fused kernel
for a registered tree and MuJoCo Warp's own code for anything else.
`PhysicsOptions.warp_fused_factor` (threads a world, default 32; 0:
MuJoCo Warp's own factor) is what `physics.put_model` installs.

The registry is keyed by what the call can see without reading the device
(nv, the factor's width and the per-level update counts); if two registered
models share a key but differ in their trees, or one asked for the fused
factor and one did not, that key falls back to MuJoCo Warp's code.

On one H200 (2026-12-25, 32,768 envs) the physics ran 1.24x MuJoCo Warp's
factor's speed at 32 threads a world (111,694 against 90,026 policy
steps/s), 1.15x at 64, 1.03x at 128 (docs/BENCHMARKS.md). The hook reads
MuJoCo Warp internals (`smooth._factor_i_sparse`, `Model.qLD_updates`)
as they are at the pinned mujoco-mjx 3.17.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

# Threads a world (one block each) on a GPU by default
# (PhysicsOptions.warp_fused_factor); one on a CPU, where Warp runs a
# block's threads one after the other.
BLOCK_DIM = 32

_LOCK = threading.Lock()
# key -> _Device (fused), False (MuJoCo Warp's own asked for), or None
# (ambiguous: two registrations disagree; MuJoCo Warp's own).
_REGISTRY: dict = {}
_ORIGINAL = None       # MuJoCo Warp's own smooth._factor_i_sparse


@dataclasses.dataclass(frozen=True)
class Tables:
  """The fused factor's index tables for one tree layout (host arrays).

  Per level, in processing order (deepest rows first):
  `pairs[pair_off[l]:pair_off[l + 1]]` are (address of L[k, i], address of
  L[k, k]); `targets[target_off[l]:target_off[l + 1]]` are (address of
  L[i, j], first term, end term); each term (a, b, c) contributes
  L[a] * L[b] (* L[c] where c >= 0) to its target.
  """
  pairs: np.ndarray       # (P, 2) int32
  pair_off: np.ndarray    # (levels + 1,) int32
  targets: np.ndarray     # (T, 3) int32
  target_off: np.ndarray  # (levels + 1,) int32
  terms: np.ndarray       # (Q, 3) int32
  diag: np.ndarray        # (nv,) int32: address of L[k, k]

  def same(self, other: "Tables") -> bool:
    return all(np.array_equal(getattr(self, f.name), getattr(other, f.name))
               for f in dataclasses.fields(self))


def build_tables(updates, rownnz, rowadr) -> Tables:
  """The tables from MuJoCo Warp's per-depth updates (`Model.qLD_updates`:
  for each depth, rows (i, k, address of L[k, i]) with i at that depth and
  k a descendant) and the mass matrix's CSR (`M_rownnz`, `M_rowadr`)."""
  rownnz = np.asarray(rownnz, np.int64)
  rowadr = np.asarray(rowadr, np.int64)
  diag = rowadr + rownnz - 1
  pairs, targets, terms = [], [], []
  pair_off, target_off = [0], [0]
  for level in reversed(range(len(updates))):
    u = np.asarray(updates[level], np.int64).reshape(-1, 3)
    by_row: dict = {}
    for i, k, adr_ki in u:
      pairs.append((adr_ki, diag[k]))
      by_row.setdefault(int(i), []).append((int(k), int(adr_ki)))
    for i, ks in sorted(by_row.items()):
      for j in range(rownnz[i]):
        start = len(terms)
        for k, adr_ki in ks:
          if j == rownnz[i] - 1:   # the diagonal: L[k, i]^2 * L[k, k]
            terms.append((adr_ki, adr_ki, diag[k]))
          else:                    # L[k, j] * L[k, i] (already divided)
            terms.append((rowadr[k] + j, adr_ki, -1))
        targets.append((rowadr[i] + j, start, len(terms)))
    pair_off.append(len(pairs))
    target_off.append(len(targets))
  as32 = lambda a, w: np.asarray(a, np.int32).reshape(-1, w)  # noqa: E731
  return Tables(pairs=as32(pairs, 2), pair_off=np.asarray(pair_off, np.int32),
                targets=as32(targets, 3),
                target_off=np.asarray(target_off, np.int32),
                terms=as32(terms, 3), diag=diag.astype(np.int32))


def factor_reference(M: np.ndarray, t: Tables) -> tuple[np.ndarray,
                                                        np.ndarray]:
  """The fused kernel's arithmetic in NumPy, one world: (L, 1 / diag)."""
  L = np.array(M, np.float64)
  for lev in range(len(t.pair_off) - 1):
    for a, d in t.pairs[t.pair_off[lev]:t.pair_off[lev + 1]]:
      L[a] /= L[d]
    for dest, q0, q1 in t.targets[t.target_off[lev]:t.target_off[lev + 1]]:
      acc = 0.0
      for a, b, c in t.terms[q0:q1]:
        acc += L[a] * L[b] * (L[c] if c >= 0 else 1.0)
      L[dest] -= acc
  return L, 1.0 / L[t.diag]


def _key(nv: int, width: int, sizes) -> tuple:
  return (int(nv), int(width), tuple(int(s) for s in sizes))


def install(mx, m, threads: int = BLOCK_DIM, device=None) -> None:
  """Registers the Warp model `mx` (made from the MjModel `m`) for the fused
  factor with `threads` threads a world on a GPU (0: registers that this
  layout keeps MuJoCo Warp's own factor), routes MuJoCo Warp's sparse
  factor through `factor_i_sparse`, and makes the tables' arrays on
  `device` (the JAX or Warp device `mx` runs on; Warp's default if None)."""
  sizes = tuple(int(np.asarray(u).reshape(-1, 3).shape[0])
                for u in mx._impl.qLD_updates)
  if not sizes:
    return  # no sparse tree: MuJoCo Warp's dense blocks do all of it
  rownnz, rowadr = np.asarray(m.M_rownnz), np.asarray(m.M_rowadr)
  key = _key(m.nv, m.nC, sizes)
  entry = (_Device(build_tables(mx._impl.qLD_updates, rownnz, rowadr),
                   int(threads)) if threads > 0 else False)
  with _LOCK:
    if key not in _REGISTRY:
      _REGISTRY[key] = entry
    elif not _agree(_REGISTRY[key], entry):
      _REGISTRY[key] = None   # ambiguous: MuJoCo Warp's own code
    _patch()
  prepare(device)


def _agree(old, new) -> bool:
  if old is None or old is False or new is False:
    return old is new
  return old.threads == new.threads and old.tables.same(new.tables)


def reset() -> None:
  """Forgets every registered tree (MuJoCo Warp's own factor for all of
  them until the next `install`); graphs already captured keep theirs."""
  with _LOCK:
    _REGISTRY.clear()


class _Device:
  """A `Tables`, the threads a world, and, once a device asks, the tables'
  Warp arrays there (made outside graph capture: `install` makes them on
  the model's device)."""

  def __init__(self, tables: Tables, threads: int):
    self.tables = tables
    self.threads = threads
    self._arrays: dict = {}

  def arrays(self, device):
    import warp as wp  # pylint: disable=import-outside-toplevel
    name = str(device)
    if name not in self._arrays:
      t = self.tables
      self._arrays[name] = dict(
          pairs=wp.array(t.pairs, dtype=wp.vec2i, device=device),
          pair_off=wp.array(t.pair_off, dtype=int, device=device),
          targets=wp.array(t.targets, dtype=wp.vec3i, device=device),
          target_off=wp.array(t.target_off, dtype=int, device=device),
          terms=wp.array(t.terms, dtype=wp.vec3i, device=device),
          diag=wp.array(t.diag, dtype=int, device=device))
    return self._arrays[name]


def prepare(device=None) -> None:
  """Makes every registered tree's arrays on `device` (a JAX or Warp
  device; Warp's default if None), outside any graph capture: a graph
  being captured cannot copy them from the host."""
  import warp as wp  # pylint: disable=import-outside-toplevel
  if hasattr(device, "platform"):   # a JAX device
    device = wp.device_from_jax(device)
  device = wp.get_device(device)
  with _LOCK:
    for entry in _REGISTRY.values():
      if isinstance(entry, _Device):
        entry.arrays(device)


_KERNEL = None


def _kernel():
  global _KERNEL
  if _KERNEL is not None:
    return _KERNEL
  import warp as wp  # pylint: disable=import-outside-toplevel

  @wp.func_native(snippet="WP_TILE_SYNC();")
  def _sync():
    pass

  @wp.kernel(module="unique", enable_backward=False)
  def fused_ldl(pairs: wp.array(dtype=wp.vec2i),
                pair_off: wp.array(dtype=int),
                targets: wp.array(dtype=wp.vec3i),
                target_off: wp.array(dtype=int),
                terms: wp.array(dtype=wp.vec3i),
                diag: wp.array(dtype=int),
                nlevels: int,
                L: wp.array2d(dtype=float),
                D: wp.array2d(dtype=float)):
    w, tid = wp.tid()
    nthreads = wp.block_dim()
    for lev in range(nlevels):
      for p in range(pair_off[lev] + tid, pair_off[lev + 1], nthreads):
        pr = pairs[p]
        L[w, pr[0]] = L[w, pr[0]] / L[w, pr[1]]
      _sync()
      for q in range(target_off[lev] + tid, target_off[lev + 1], nthreads):
        tg = targets[q]
        acc = float(0.0)
        for r in range(tg[1], tg[2]):
          tm = terms[r]
          v = L[w, tm[0]] * L[w, tm[1]]
          if tm[2] >= 0:
            v = v * L[w, tm[2]]
          acc += v
        L[w, tg[0]] = L[w, tg[0]] - acc
      _sync()
    for k in range(tid, diag.shape[0], nthreads):
      D[w, k] = 1.0 / L[w, diag[k]]

  _KERNEL = fused_ldl
  return _KERNEL


def factor_i_sparse(m, d, M, L, D):
  """MuJoCo Warp's `smooth._factor_i_sparse(m, d, M, L, D)`: the fused
  kernel for a registered tree, MuJoCo Warp's own code otherwise."""
  import warp as wp  # pylint: disable=import-outside-toplevel
  entry = _REGISTRY.get(_key(m.nv, L.shape[1],
                             (u.shape[0] for u in m.qLD_updates)))
  if not isinstance(entry, _Device):
    return _ORIGINAL(m, d, M, L, D)
  device = L.device
  a = entry.arrays(device)
  wp.copy(L, M)
  block = entry.threads if device.is_cuda else 1
  wp.launch(_kernel(), dim=(d.nworld, block),
            inputs=[a["pairs"], a["pair_off"], a["targets"], a["target_off"],
                    a["terms"], a["diag"], len(entry.tables.pair_off) - 1],
            outputs=[L, D], block_dim=block, device=device)


def _patch() -> None:
  global _ORIGINAL
  from mujoco.mjx.third_party.mujoco_warp._src import smooth  # pylint: disable=import-outside-toplevel
  if _ORIGINAL is None:
    _ORIGINAL = smooth._factor_i_sparse
  smooth._factor_i_sparse = factor_i_sparse
