"""docs/CONFIG.md matches the config dataclasses (docs/gen_config.py)."""

import importlib.util
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def gen():
  spec = importlib.util.spec_from_file_location(
      "gen_config", os.path.join(ROOT, "docs", "gen_config.py"))
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def test_config_doc_is_up_to_date(gen):
  doc = open(gen.DOC, encoding="utf-8").read()
  assert doc.startswith(gen.HEADER)
  present = 0
  for module, name, _ in gen.CONFIGS:
    cls = gen.load(module, name)
    if cls is None:  # a stage not in this checkout keeps its last table
      continue
    present += 1
    assert gen.table(cls) in doc, (
        f"docs/CONFIG.md: the table of {name} is out of date; run "
        "python docs/gen_config.py")
  assert present >= 10


def test_table_reads_types_defaults_and_comments(gen):
  from egokin.evaluation import EvalConfig
  from egokin.train.config import PPOConfig
  t = gen.table(PPOConfig)
  assert "| `policy_hidden_sizes` | `tuple[int, ...]` | `(1024, 512)` |" in t
  assert "| `value_clip_eps` | `float` | `0.0` | > 0: PPO2-style" in t
  assert "| _Networks._ | | | |" in t
  assert "m; a humanoid-object contact closer" in gen.table(EvalConfig)


def test_user_data_vio_conversion_recovers_the_head_pose():
  """docs/USER_DATA.md's VIO -> head conversion, on a MuJoCo camera pose."""
  import mujoco
  import numpy as np
  rotation = pytest.importorskip("scipy.spatial.transform").Rotation
  from egokin import kinematics
  from egokin.model import build_scene, humanoid
  scene = build_scene()
  m, d = scene.model, mujoco.MjData(scene.model)
  q = kinematics.rest_qpos().astype(np.float64)
  q[7:] = np.random.default_rng(0).uniform(-0.3, 0.3, 69)
  q[3:7] = rotation.random(random_state=1).as_quat()[[3, 0, 1, 2]]
  d.qpos[:76] = q
  mujoco.mj_forward(m, d)
  cam, head = scene.ids.head_camera, scene.ids.body[13]
  y_up = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]).T  # z-up -> y-up
  pos = (y_up @ d.cam_xpos[cam])[None]
  quat = rotation.from_matrix(y_up @ d.cam_xmat[cam].reshape(3, 3)).as_quat()
  text = open(os.path.join(ROOT, "docs", "USER_DATA.md")).read()
  code = text[text.index("def head_from_vio"):
              text.index('write_trajectory("head.csv"')]
  ns = {"np": np, "R": rotation, "humanoid": humanoid}
  exec(code, ns)  # noqa: S102 - the documented snippet itself
  out = ns["head_from_vio"](None, pos, quat[None],
                            head_height=d.xpos[head][2])
  np.testing.assert_allclose(out[0, :3], d.xpos[head], atol=1e-9)
  sign = np.sign(out[0, 3] * d.xquat[head][0])
  np.testing.assert_allclose(sign * out[0, 3:], d.xquat[head], atol=1e-9)
