"""Checkpoints read without a template (a run's params for export or
evaluation) restore on this process's device, whichever device wrote them:
a run trained on a GPU is exported and evaluated on a laptop's CPU."""

import json
import os

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from egokin.train import checkpoint as ckpt_lib


@flax.struct.dataclass
class _State:
  params: dict
  iteration: jnp.ndarray


class _Config:
  def to_dict(self):
    return {"lr": 0.5}


def _as_if_written_on_a_gpu(item_dir):
  """Rewrites the saved shardings' device to cuda:0, as a GPU run writes."""
  path = os.path.join(item_dir, "_sharding")
  with open(path) as f:
    table = json.load(f)
  here = str(jax.local_devices()[0])
  assert all(here in v for v in table.values())
  with open(path, "w") as f:
    json.dump({k: v.replace(here, "cuda:0") for k, v in table.items()}, f)


def test_restore_raw_of_a_gpu_checkpoint_on_this_device(tmp_path):
  w = np.arange(6, dtype=np.float32).reshape(2, 3)
  state = _State(params={"w": jnp.asarray(w), "b": jnp.ones(4, jnp.int32)},
                 iteration=jnp.asarray(3, jnp.int32))
  ckpt = ckpt_lib.Checkpointer(str(tmp_path), max_to_keep=None)
  assert ckpt.save(state, _Config())
  ckpt.close()
  _as_if_written_on_a_gpu(tmp_path / "ckpt_3" / "state")
  ckpt = ckpt_lib.Checkpointer(str(tmp_path), max_to_keep=None,
                               read_only=True)
  try:
    # Orbax alone puts each array back on the device that wrote it.
    with pytest.raises(Exception):
      ckpt._manager.restore(3, args=ocp.args.Composite(  # pylint: disable=protected-access
          state=ocp.args.StandardRestore()))
    raw, config = ckpt.restore_raw(3)
    assert ckpt.saved_shapes(3) == {"params/b": (4,), "params/w": (2, 3),
                                    "iteration": ()}
  finally:
    ckpt.close()
  assert config == {"lr": 0.5}
  np.testing.assert_array_equal(raw["params"]["w"], w)
  np.testing.assert_array_equal(raw["params"]["b"], np.ones(4))
  assert int(raw["iteration"]) == 3
  assert raw["params"]["w"].devices() == {jax.local_devices()[0]}
