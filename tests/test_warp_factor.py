"""egokin's fused sparse LDL factor for MuJoCo Warp (egokin/warp_factor.py)
against C MuJoCo's `mj_factorM`: its arithmetic in NumPy, its Warp kernel
on the CPU, and the factor MJX's Warp implementation computes with it
installed, for the humanoid alone and with a free object (a dense block
beside the sparse tree). Skipped where warp-lang is not installed."""

import mujoco
import numpy as np
import pytest

pytest.importorskip("warp")

from mujoco import mjx  # noqa: E402

from egokin import physics, warp_factor  # noqa: E402
from egokin.model import build_scene  # noqa: E402


@pytest.fixture(scope="module")
def humanoid():
  return build_scene(()).model


@pytest.fixture(autouse=True)
def fresh_registry():
  warp_factor.reset()
  yield
  warp_factor.reset()


def _posed(m, seed):
  """C MuJoCo's data at a random pose, its mass matrix factored."""
  d = mujoco.MjData(m)
  rng = np.random.default_rng(seed)
  d.qpos[:] = m.qpos0
  jnt = m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
  d.qpos[m.jnt_qposadr[jnt]] = rng.uniform(-0.8, 0.8, jnt.sum())
  mujoco.mj_forward(m, d)
  return d


def _tables(m):
  mx = physics.put_model(m, impl="warp", fused_factor=0)
  return warp_factor.build_tables(mx._impl.qLD_updates, m.M_rownnz,
                                  m.M_rowadr)


def test_tables_count_mujocos_updates(humanoid):
  """One multiplier a (descendant, ancestor) pair, one target a factor
  entry below the root row, one term a (target, descendant) product: the
  work of MuJoCo's mj_factorI, regrouped."""
  t = _tables(humanoid)
  nv, parent = humanoid.nv, humanoid.dof_parentid
  depth = np.zeros(nv, int)
  for k in range(1, nv):
    depth[k] = depth[parent[k]] + 1
  assert len(t.pairs) == depth.sum() == 1146
  assert t.pair_off[-1] == len(t.pairs) and t.target_off[-1] == len(t.targets)
  has_child = np.zeros(nv, bool)
  has_child[parent[parent >= 0]] = True
  assert len(t.targets) == humanoid.M_rownnz[has_child].sum()
  # Deepest rows first: the first level's targets are rows at the greatest
  # depth that has descendants, the last level's the root's first dof.
  first = t.targets[t.target_off[0]:t.target_off[1], 0]
  rows = np.searchsorted(humanoid.M_rowadr, first, side="right") - 1
  assert set(depth[rows]) == {depth[has_child].max()}
  assert t.targets[-1, 0] == humanoid.M_rowadr[0]


@pytest.mark.parametrize("seed", [0, 1])
def test_reference_arithmetic_is_mujocos_factor(humanoid, seed):
  d = _posed(humanoid, seed)
  L, dinv = warp_factor.factor_reference(d.M, _tables(humanoid))
  np.testing.assert_allclose(L, d.qLD, rtol=1e-10, atol=1e-12)
  np.testing.assert_allclose(dinv, d.qLDiagInv, rtol=1e-10)


def test_kernel_on_cpu_matches_mujoco(humanoid):
  """Three worlds at three poses in one launch, float32."""
  import warp as wp
  t = _tables(humanoid)
  ds = [_posed(humanoid, s) for s in range(3)]
  cpu = wp.get_device("cpu")
  M = wp.array(np.stack([d.M for d in ds]).astype(np.float32), device=cpu)
  L = wp.zeros_like(M)
  D = wp.zeros((3, humanoid.nv), dtype=float, device=cpu)
  wp.copy(L, M)
  a = warp_factor._Device(t, 1).arrays(cpu)  # pylint: disable=protected-access
  wp.launch(warp_factor._kernel(), dim=(3, 1),  # pylint: disable=protected-access
            inputs=[a["pairs"], a["pair_off"], a["targets"], a["target_off"],
                    a["terms"], a["diag"], len(t.pair_off) - 1],
            outputs=[L, D], block_dim=1, device=cpu)
  for w, d in enumerate(ds):
    scale = np.abs(d.qLD).max()
    np.testing.assert_allclose(L.numpy()[w], d.qLD, atol=1e-5 * scale)
    np.testing.assert_allclose(D.numpy()[w], d.qLDiagInv, rtol=1e-4)


def _mjx_factor(m, d, fused_factor):
  mx = physics.put_model(m, impl="warp", fused_factor=fused_factor)
  dx = physics.make_mjx_data(mx, m)
  dx = dx.replace(qpos=d.qpos.astype(np.float32))
  dx = mjx.forward(mx, dx)
  return (np.asarray(dx._impl.qLD)[..., mx._impl.qLD_block_total:],
          np.asarray(dx._impl.qLDiagInv))


@pytest.mark.parametrize("objects", [(), ("box",)])
def test_mjx_warp_factor_with_it_installed_matches_mujoco(objects):
  """MJX's forward on Warp with the fused factor (the default) gives C
  MuJoCo's factor, with the factor routed through it; the box's free joint
  is a dense block beside the humanoid's sparse tree."""
  from mujoco.mjx.third_party.mujoco_warp._src import smooth
  m = build_scene(objects).model
  d = _posed(m, 3)
  calls = []
  kernel = warp_factor._kernel  # pylint: disable=protected-access

  def counted():
    calls.append(1)
    return kernel()
  warp_factor._kernel = counted  # pylint: disable=protected-access
  try:
    L, dinv = _mjx_factor(m, d, warp_factor.BLOCK_DIM)
  finally:
    warp_factor._kernel = kernel  # pylint: disable=protected-access
  assert smooth._factor_i_sparse is warp_factor.factor_i_sparse  # pylint: disable=protected-access
  assert calls, "the fused kernel did not run"
  sparse = m.dof_treeid == m.dof_treeid[0]   # the humanoid's tree
  assert sparse.sum() == 75 and m.nv == 75 + 6 * len(objects)
  rows = [np.arange(m.M_rowadr[k], m.M_rowadr[k] + m.M_rownnz[k])
          for k in np.flatnonzero(sparse)]
  rows = np.concatenate(rows)
  scale = np.abs(d.qLD).max()
  np.testing.assert_allclose(L[rows], d.qLD[rows], atol=2e-5 * scale)
  np.testing.assert_allclose(dinv[sparse], d.qLDiagInv[sparse], rtol=1e-4)


def test_default_threads_are_the_options_default():
  from egokin.model import PhysicsOptions
  assert PhysicsOptions().warp_fused_factor == warp_factor.BLOCK_DIM == 32


def test_registry_falls_back_where_asked_or_ambiguous(humanoid):
  """fused_factor=0 keeps MuJoCo Warp's kernel per depth; two registrations
  of one layout that disagree fall back to it too; both give C MuJoCo's
  factor."""
  key = next(iter(_registered(humanoid, warp_factor.BLOCK_DIM)))
  assert isinstance(warp_factor._REGISTRY[key], warp_factor._Device)  # pylint: disable=protected-access
  physics.put_model(humanoid, impl="warp", fused_factor=64)
  assert warp_factor._REGISTRY[key] is None  # pylint: disable=protected-access
  warp_factor.reset()
  assert _registered(humanoid, 0) == {key: False}
  d = _posed(humanoid, 4)
  L, _ = _mjx_factor(humanoid, d, 0)
  np.testing.assert_allclose(L, d.qLD, atol=2e-5 * np.abs(d.qLD).max())
  with pytest.raises(ValueError, match="warp_fused_factor"):
    physics.put_model(humanoid, impl="warp", fused_factor=-1)


def _registered(m, threads):
  physics.put_model(m, impl="warp", fused_factor=threads)
  return dict(warp_factor._REGISTRY)  # pylint: disable=protected-access
