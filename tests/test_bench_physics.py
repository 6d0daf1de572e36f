"""`egokin bench physics`'s MJX row (CPU, JAX implementation, 2 envs)."""

import pytest

from egokin.bench import physics as bp
from egokin.model.scene import PhysicsOptions


@pytest.mark.slow  # ~40-70 s of compiling on 2 cores
def test_bench_mjx_row():
  row = bp.bench_mjx(PhysicsOptions(), envs=2, policy_steps=2, repeats=1)
  assert row["backend"] == "mjx-jax" and row["envs"] == 2
  assert row["warp_max_envs"] is None  # no Warp contact buffer
  assert row["policy_steps_per_s"] > 0 and row["compile_s"] > 0
  # 15 substeps of 450 Hz physics per 30 Hz policy step
  assert row["physics_steps_per_s"] == pytest.approx(
      15 * row["policy_steps_per_s"])
  assert row["diverged"] == 0  # random controls from the rest pose


def test_bench_physics_options_take_any_physics_field():
  """`egokin bench physics|parity --physics KEY=VALUE` sets any
  PhysicsOptions field after the named flags; a bad key names the field."""
  from egokin import cli
  from egokin.commands import bench
  parser = cli.build_parser()
  args = parser.parse_args(["bench", "physics", "--impl", "warp",
                            "--iterations", "2", "--physics",
                            "warp_dense_mass_max=80"])
  opt = bench._options(args)
  assert (opt.mjx_impl, opt.iterations, opt.warp_dense_mass_max) == (
      "warp", 2, 80)
  args = parser.parse_args(["bench", "parity", "--physics",
                            "warp_dense_mas_max=80"])
  with pytest.raises(ValueError, match="did you mean"):
    bench._options(args)
