"""Kinematic policies as report methods; the estimation benchmark's pieces."""

import jax
import numpy as np
import pytest

from egokin.policies import kinematic as kin
from egokin.report import methods
from egokin.train import kinpoly_methods as km


def _take(n=6, cls=0):
  head = np.tile(np.array([0.0, 0.0, 1.6, 1.0, 0.0, 0.0, 0.0], np.float32),
                 (n, 1))
  one_hot = np.zeros((n, 4), np.float32)
  one_hot[:, 0] = 1.0
  return {"head_pose": head, "obj_pose": np.tile(
      np.array([1.0, 0, 0, 1, 0, 0, 0], np.float32), (n, 1)),
          "obj_class": cls, "action_one_hot": one_hot}


def test_take_inputs_uses_observations_only():
  x = km.take_inputs(methods.TakeInputs("sit-1", _take(),
                                        features=np.ones((6, 8))))
  assert set(x) == {"cam_pose", "obj_pose", "obj_class", "action",
                    "features"}
  np.testing.assert_array_equal(x["obj_class"], 0)
  assert x["cam_pose"].shape == (6, 7) and x["features"].shape == (6, 8)
  x = km.take_inputs(methods.TakeInputs("walk-1", dict(_take(), obj_pose=None,
                                                       obj_class=-1)))
  np.testing.assert_array_equal(x["obj_pose"], 0.0)
  assert "features" not in x
  # The authors' takes have no obj_class: the action's object (push: the
  # box, class 1), the one the evaluation judges against.
  authors = {k: v for k, v in _take().items() if k != "obj_class"}
  authors["action_one_hot"] = np.tile([0.0, 1.0, 0.0, 0.0], (6, 1))
  x = km.take_inputs(methods.TakeInputs("push-1", authors))
  np.testing.assert_array_equal(x["obj_class"], 1)
  from egokin import evaluation
  assert evaluation.take_object_class(authors) == 1
  assert evaluation.take_object_class(
      dict(authors, action_one_hot=np.zeros((6, 4)))) == -1
  assert evaluation.take_object_class(dict(authors, obj_class=-1)) == -1


def test_kinematic_rollout_equals_the_policy_loop():
  cfg = kin.KinPolicyConfig(use_features=False, step_gru=8, step_mlp=(8,),
                            init_gru=8, init_mlp=(8,))
  policy = kin.make_kinematic_policy(cfg)
  params = policy.init(jax.random.PRNGKey(0))
  x = km.take_inputs(methods.TakeInputs("sit-1", _take()))
  q = km._kinematic_rollout(policy, params, x)  # noqa: SLF001
  assert q.shape == (6, 76) and np.all(np.isfinite(q))
  # Step by step with predict_next from the init pose.
  from egokin.estimate import with_prev_camera
  inputs = {k: np.asarray(v) for k, v in with_prev_camera(x).items()}
  q_t = np.asarray(policy.initial_pose(params, inputs))
  np.testing.assert_allclose(q[0], q_t, atol=1e-5)
  h = policy.initial_carry(params)
  for t in range(5):
    nxt = {k: v[t + 1] for k, v in inputs.items()}
    h, q_t, _ = policy.predict_next(params, h, q_t, nxt)
    np.testing.assert_allclose(q[t + 1], q_t, atol=1e-4)


def test_missing_runs_are_skipped_with_the_reason(tmp_path):
  methods.load_plugins()
  for name in ("kinpoly-sl", "kinpoly-dyna", "sl+uhc", "dyna-no-camera"):
    with pytest.raises(methods.MethodUnavailable, match="--checkpoint"):
      methods.make_method(name, str(tmp_path / "none"))


def test_the_no_camera_ablation_refuses_a_policy_that_reads_the_camera():
  methods.load_plugins()
  with pytest.raises(methods.MethodUnavailable, match="use_camera=true"):
    methods.make_method("dyna-no-camera", km.DEFAULTS["kinpoly-dyna"])
  m = methods.make_method("dyna-sl-only", km.DEFAULTS["kinpoly-dyna"])
  assert m.simulated and m.table == "ablation"
  # The shipped Alg. 2 run is both kinpoly-dyna and dyna-sl-only: a report
  # runs it once (Method.same_as); another run is another method.
  assert m.same_as == methods.make_method("kinpoly-dyna", None).same_as
  # The shipped default (assets/kinpoly/dyna_nocam) fits it.
  m = methods.make_method("dyna-no-camera", None)
  assert m.checkpoints[0] == km.DEFAULTS["dyna-no-camera"]
  assert m.same_as != methods.make_method("kinpoly-dyna", None).same_as


def test_fall_is_the_first_frame_with_the_head_below_half_a_metre(
    humanoid_scene):
  import mujoco
  from scipy.spatial.transform import Rotation
  from egokin import estimate
  from egokin.model import smpl_constants as C
  assert estimate.first_fall(np.array([1.6, 1.2, 0.55, 0.49, 1.0])) == 3
  assert estimate.first_fall(np.array([1.6, 0.5, 0.5])) is None  # not below
  assert estimate.first_fall(np.array([0.2]), threshold=0.1) is None
  # A diverged (NaN) frame is a fall: the batched MJX estimator leaves NaN.
  assert estimate.first_fall(np.array([1.6, 1.5, np.nan, np.nan])) == 2
  # The report's fall: the earlier of a low head and a divergence.
  heights = np.array([1.6, 1.2, 0.4, 0.3])
  assert estimate.fall_frame(heights) == 2
  assert estimate.fall_frame(heights, diverged=1) == 1
  assert estimate.fall_frame(heights, diverged=3) == 2
  assert estimate.fall_frame(np.array([1.6, 1.5]), diverged=1) == 1
  assert estimate.fall_frame(np.array([1.6, 1.5])) is None
  # A standing pose and the same pose lying on its back, 0.15 m up: the head
  # heights are MuJoCo's, and only the second pose has fallen.
  stand = np.zeros(76)
  stand[2], stand[3] = 0.95, 1.0
  lie = stand.copy()
  lie[2] = 0.15
  xyzw = Rotation.from_euler("y", -90, degrees=True).as_quat()
  lie[3:7] = np.roll(xyzw, 1)
  heights = estimate.head_heights(np.stack([stand, lie]))
  m = humanoid_scene.model
  d = mujoco.MjData(m)
  head = int(humanoid_scene.ids.body[C.HEAD_ID])
  for q, h in zip((stand, lie), heights):
    d.qpos[:76] = q
    mujoco.mj_kinematics(m, d)
    assert abs(h - d.xpos[head, 2]) < 1e-5
  assert heights[0] > 1.2 and heights[1] < 0.4
  assert estimate.first_fall(heights) == 1


def test_every_tracked_method_uses_the_reports_uhc(tmp_path):
  """`egokin report --uhc DIR`: sl+uhc, the closed loops and uhc-replay all
  run the given controller (recorded as their checkpoint); kinpoly-sl and
  the baselines do not track, and a missing UHC skips with its path."""
  import os
  import shutil
  from egokin.policies import uhc as uhc_lib
  from egokin.report import runner
  methods.load_plugins()
  mine = str(tmp_path / "my_uhc")
  shutil.copytree(uhc_lib.DEFAULT_DIR, mine)
  tracked = ("uhc-replay", "sl+uhc", "kinpoly-dyna", "dyna-sl-only",
             "dyna-no-camera", "dyna-full")
  assert {n for n in methods.registered_methods()
          if methods.tracks_with_uhc(n)} == set(tracked)
  ready, status = runner.resolve_methods(
      ("uhc-replay", "sl+uhc", "kinpoly-dyna", "kinpoly-sl"), {}, uhc=mine)
  assert [m.name for m in ready] == ["uhc-replay", "sl+uhc", "kinpoly-dyna",
                                     "kinpoly-sl"]
  got = {m.name: [os.path.abspath(c) for c in m.checkpoints] for m in ready}
  assert got["uhc-replay"] == [os.path.abspath(mine)]
  assert got["sl+uhc"][-1] == os.path.abspath(mine)
  assert got["kinpoly-dyna"][-1] == os.path.abspath(mine)
  assert all(os.path.abspath(mine) not in c for c in got["kinpoly-sl"])
  # uhc-replay's own checkpoint still wins over the report's UHC.
  m = methods.make_method("uhc-replay", uhc_lib.DEFAULT_DIR, uhc=mine)
  assert m.checkpoints == (uhc_lib.DEFAULT_DIR,)
  for name in tracked[1:]:
    with pytest.raises(methods.MethodUnavailable, match="no UHC at .*nope"):
      methods.make_method(name, None, uhc=str(tmp_path / "nope"))
  ready, status = runner.resolve_methods(("sl+uhc",), {},
                                         uhc=str(tmp_path / "nope"))
  assert not ready and "no UHC at" in status["sl+uhc"]["reason"]
