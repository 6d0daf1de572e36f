"""Head-camera rendering: the `egokin synth video` hook, where the camera looks,
and the direction of rendered optical flow. Skipped without a GL backend."""

import argparse
import json
import os
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from egokin.model import humanoid
from egokin.observe import flow as flow_lib
from egokin.observe import render


@pytest.fixture(scope="module")
def gl():
  try:
    return render.select_gl_backend()
  except render.RenderBackendError as e:
    pytest.skip(f"no headless GL backend: {e}")


@pytest.fixture(scope="module")
def rest_qpos(humanoid_scene):
  return np.array(humanoid_scene.model.qpos0[:76])


def _walk(q0, n, dx=0.0, dy=-0.02):
  q = np.tile(q0, (n, 1))
  q[:, 0] += dx * np.arange(n)
  q[:, 1] += dy * np.arange(n)
  return q


def _library(clips):
  """A MotionLibrary of (name, qpos (T, 76), obj_class, obj_pose (T, 7)).

  Built directly (not via MotionClip.from_qpos, whose forward kinematics
  compile takes many seconds on CPU); rendering reads only qpos, obj_pose,
  lengths, obj_class and names.
  """
  import jax.numpy as jnp
  from egokin.motion import library
  n, t = len(clips), max(len(c[1]) for c in clips)
  qpos = np.zeros((n, t, 76), np.float32)
  obj = np.zeros((n, t, 7), np.float32)
  for i, (_, q, _, o) in enumerate(clips):
    qpos[i] = np.concatenate([q, np.repeat(q[-1:], t - len(q), 0)])
    obj[i] = np.concatenate([o, np.repeat(o[-1:], t - len(o), 0)])
  z = lambda *s: jnp.zeros((n, t) + s)
  return library.MotionLibrary(
      qpos=jnp.asarray(qpos), qvel=z(75), body_pos=z(24, 3),
      body_quat=z(24, 4), head_pose=z(7), obj_pose=jnp.asarray(obj),
      lengths=jnp.asarray([len(c[1]) for c in clips], jnp.int32),
      action_id=jnp.asarray([4 if c[2] < 0 else c[2] for c in clips],
                            jnp.int32),
      obj_class=jnp.asarray([c[2] for c in clips], jnp.int32),
      names=tuple(c[0] for c in clips), split=("train",) * n)


def test_synth_video_writes_decodable_mp4s(gl, rest_qpos, tmp_path):
  from egokin.commands import video as video_cmd
  from egokin.motion import library
  chair = np.tile([0.0, -1.5, 0.0, 1.0, 0.0, 0.0, 0.0], (6, 1))
  box = np.tile([1.6, -1.4, 0.84, 1.0, 0.0, 0.0, 0.0], (5, 1))
  box[:, 0] += 0.05 * np.arange(5)  # the push box slides along +x
  lib = _library([("walk/01", _walk(rest_qpos, 8), -1, np.zeros((8, 7))),
                  ("sit 02", _walk(rest_qpos, 6), 0, chair),
                  ("push-03", _walk(rest_qpos, 5), 1, box)])
  lib_path = tmp_path / "lib.npz"
  library.save(lib, str(lib_path))
  parser = argparse.ArgumentParser()
  video_cmd.add_video_parser(parser.add_subparsers())
  out = tmp_path / "videos"
  args = parser.parse_args(["video", "--motions", str(lib_path), "--out",
                            str(out), "--size", "64", "--preview",
                            "--domain", "real", "--seed", "3",
                            "--limit", "2"])
  assert args.func(args) == 0
  manifest = json.loads((out / "videos.json").read_text())
  assert [t["name"] for t in manifest["takes"]] == ["walk/01", "sit 02"]
  assert not (out / "push-03.mp4").exists()  # --limit 2
  for name, n in (("walk_01", 8), ("sit_02", 6)):
    for suffix in ("", "_third"):
      cap = cv2.VideoCapture(str(out / f"{name}{suffix}.mp4"))
      assert cap.isOpened()
      assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
      frames = []
      while True:
        ok, f = cap.read()
        if not ok:
          break
        frames.append(f)
      cap.release()
      assert len(frames) == n
      assert frames[0].shape == (64, 64, 3)
      assert np.std(frames[0]) > 1.0  # not a blank image
  assert not [f for f in os.listdir(out) if f.endswith(".tmp.mp4")]
  # The push box (free joint) follows obj_pose.
  args = parser.parse_args(["video", "--motions", str(lib_path), "--out",
                            str(out), "--size", "64"])
  assert args.func(args) == 0
  cap = cv2.VideoCapture(str(out / "push-03.mp4"))
  assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 5
  cap.release()
  take = render.takes_from_library(library.load(str(lib_path)))[2]
  scene = render.build_take_scene(take)
  import mujoco
  d = mujoco.MjData(scene.model)
  render.set_frame(scene, d, take.qpos[4], take.obj_pose[4])
  np.testing.assert_allclose(d.xpos[scene.ids.object_body["box"]],
                             box[4, :3], atol=1e-6)


def _red_box_scene(root_xy, box_xyz):
  """A clutter-free mocap room enclosing the root and a bright red box."""
  xml = render.visual_scene_xml(
      seed=0, domain="mocap",
      keep_out_xy=np.array([root_xy, box_xyz[:2]]),
      room=render.RoomConfig(n_clutter=0))
  root = ET.fromstring(xml)
  ET.SubElement(root.find("asset"), "material", name="red", rgba="1 0 0 1",
                emission="1")
  ET.SubElement(root.find("worldbody"), "geom", name="red", type="box",
                size="0.25 0.25 0.25", pos=" ".join(map(str, box_xyz)),
                material="red", contype="0", conaffinity="0")
  return render.compile_scene(ET.tostring(root, encoding="unicode"))


def _red_mask(img):
  img = img.astype(int)
  return (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)


def test_camera_looks_where_the_head_faces(gl, rest_qpos, humanoid_scene):
  import mujoco
  from egokin.model import smpl_constants as C
  from egokin import rotations as rot
  m = humanoid_scene.model
  d = mujoco.MjData(m)
  d.qpos[:] = m.qpos0
  mujoco.mj_kinematics(m, d)
  head = d.xpos[humanoid_scene.ids.body[C.HEAD_ID]].copy()
  forward = np.asarray(rot.FORWARD)  # rest pose: root heading 0
  box = head + 2.0 * forward
  scene = _red_box_scene(rest_qpos[:2], box)
  size = 64
  ahead = render.Take("ahead", rest_qpos[None])
  ego, _ = render.render_take(scene, ahead, size, size)
  red = _red_mask(ego[0])
  assert red.sum() > 20
  ys, xs = np.nonzero(red)
  # The camera is pitched down 15 deg, so the box sits a little above the
  # centre; "near" = within a quarter of the image.
  assert abs(xs.mean() - size / 2) < size / 4
  assert abs(ys.mean() - size / 2) < size / 4
  behind = rest_qpos.copy()
  behind[3:7] = [0.0, 0.0, 0.0, 1.0]  # root turned 180 deg about z
  ego, _ = render.render_take(scene, render.Take("behind", behind[None]),
                              size, size)
  assert _red_mask(ego[0]).sum() == 0


def test_head_geom_hidden_only_in_the_egocentric_view(gl, rest_qpos):
  scene = render.build_take_scene(render.Take("t", rest_qpos[None]))
  import mujoco
  gid = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "Head")
  assert scene.model.geom_group[gid] == render.HEAD_GROUP
  assert render.scene_option(True).geomgroup[render.HEAD_GROUP] == 0
  assert render.scene_option(False).geomgroup[render.HEAD_GROUP] == 1


def test_scenes_vary_with_seed_and_domain(rest_qpos):
  take = render.Take("t", _walk(rest_qpos, 5))
  xs = {(dom, s): render.visual_scene_xml(seed=s, domain=dom,
                                          keep_out_xy=take.qpos[:, :2])
        for dom in ("mocap", "real") for s in (0, 1)}
  assert len(set(xs.values())) == 4
  assert render.visual_scene_xml(seed=1, domain="real") == \
      render.visual_scene_xml(seed=1, domain="real")
  root = ET.fromstring(xs[("real", 0)])
  lights = root.findall("worldbody/light")
  assert 1 <= len(lights) <= 3
  clutter = [g for g in root.iter("geom")
             if g.get("name", "").startswith("clutter")]
  for g in clutter:
    assert g.get("contype") == "0" and g.get("conaffinity") == "0"
    xy = np.array(g.get("pos").split(), float)[:2]
    assert np.min(np.linalg.norm(take.qpos[:, :2] - xy, axis=1)) > 0.8
  with pytest.raises(ValueError, match="unknown domain"):
    render.visual_scene_xml(domain="mars")


def test_rendered_sideways_translation_flow_sign(gl, rest_qpos):
  """Moving the wearer by +x world moves the scene right in the image.

  The egocentric camera's x axis (image right) is world -x at the default
  heading (humanoid.HEAD_CAMERA xyaxes = (-1, 0, 0, ...), facing -y). A
  camera step of +x world is a step of -x in camera axes, so static points
  shift by +x in camera axes: image flow dx > 0, dy ~ 0.
  """
  assert humanoid._camera_xyaxes(15.0).split()[:3] == ["-1", "0", "0"]
  textured = render.Palette(
      "test", ("checker",), ("checker",), (0.0, 1.0), (0.3, 0.8), (0.2, 1.0),
      (0, 0), (2, 2), (0.5, 0.5), 0.0, 1.0)
  qpos = np.stack([rest_qpos, rest_qpos])
  qpos[1, 0] += 0.15
  scene = render.build_take_scene(render.Take("t", qpos), seed=2,
                                  domain=textured)
  size = 96
  ego, _ = render.render_take(scene, render.Take("t", qpos), size, size)
  for method in ("dis", "farneback"):
    f = flow_lib.compute_flow(ego, flow_lib.FlowConfig(method=method))[1]
    dx, dy = np.median(f[..., 0]), np.median(f[..., 1])
    assert dx > 0.5, (method, dx, dy)
    assert abs(dy) < 0.5 * dx, (method, dx, dy)


def test_missing_gl_library_gives_a_clear_error(monkeypatch):
  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.setattr(render.ctypes.util, "find_library", lambda name: None)
  render.select_gl_backend.cache_clear()
  try:
    with pytest.raises(render.RenderBackendError, match="libEGL.so.1") as e:
      render.select_gl_backend()
    assert "apt-get install" in str(e.value)
  finally:
    monkeypatch.undo()
    render.select_gl_backend.cache_clear()
