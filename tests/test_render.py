"""Head-camera rendering: the `egokin synth video` hook, where the camera looks,
and the direction of rendered optical flow. Skipped without a GL backend."""

import argparse
import json
import os
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from conftest import require_gl

from egokin.model import humanoid
from egokin.observe import flow as flow_lib
from egokin.observe import render


@pytest.fixture(scope="module")
def gl():
  return require_gl()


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
                            str(out), "--size", "48x32"])
  assert args.func(args) == 0
  cap = cv2.VideoCapture(str(out / "push-03.mp4"))
  assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 5
  ok, frame = cap.read()
  assert ok and frame.shape == (32, 48, 3)  # width x height
  cap.release()
  for bad in ("0", "48x", "4x8x2", "big"):
    with pytest.raises(argparse.ArgumentTypeError, match="WxH"):
      video_cmd.image_size(bad)
  take = render.takes_from_library(library.load(str(lib_path)))[2]
  scene = render.build_take_scene(take)
  import mujoco
  d = mujoco.MjData(scene.model)
  render.set_frame(scene, d, take.qpos[4], take.obj_pose[4])
  np.testing.assert_allclose(d.xpos[scene.ids.object_body["box"]],
                             box[4, :3], atol=1e-6)


def _red_ball_scene(root_xy, centre, radius=0.15):
  """A clutter-free mocap room enclosing the root and a bright red ball.

  A ball, not a box: the centroid of a ball's silhouette is the projection of
  its centre to well under a pixel, while a box's shifts outward off-axis
  (about 1.6 px at 96 px for a 0.5 m box 0.5 rad off-axis) as its near face
  looms larger.
  """
  xml = render.visual_scene_xml(
      seed=0, domain="mocap",
      keep_out_xy=np.array([root_xy, centre[:2]]),
      room=render.RoomConfig(n_clutter=0))
  root = ET.fromstring(xml)
  ET.SubElement(root.find("asset"), "material", name="red", rgba="1 0 0 1",
                emission="1")
  ET.SubElement(root.find("worldbody"), "geom", name="red", type="sphere",
                size=str(radius), pos=" ".join(map(str, centre)),
                material="red", contype="0", conaffinity="0")
  return render.compile_scene(ET.tostring(root, encoding="unicode"))


def _red_mask(img):
  img = img.astype(int)
  return (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)


def _centroid(mask):
  """Mask centroid in pixels, (x right, y down); pixel i spans [i, i + 1]."""
  ys, xs = np.nonzero(mask)
  return np.array([xs.mean(), ys.mean()]) + 0.5


def _head_camera(scene, qpos):
  """The head camera's world position, orientation (3, 3; columns its x, y,
  z axes) and fovy (degrees) at `qpos`, from C MuJoCo's mj_forward."""
  import mujoco
  m = scene.model
  d = mujoco.MjData(m)
  d.qpos[:len(qpos)] = qpos
  mujoco.mj_forward(m, d)
  cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA,
                          humanoid.HEAD_CAMERA_NAME)
  return (d.cam_xpos[cam].copy(), d.cam_xmat[cam].reshape(3, 3).copy(),
          float(m.cam_fovy[cam]))


def _ego_projection(scene, qpos, point, size):
  """Where world `point` must appear in the size x size egocentric image.

  Independent of the renderer: MuJoCo's mj_forward gives the head camera's
  pose (cam_xpos, cam_xmat: columns are the camera's x, y, z axes in world;
  it looks along -z with y up), then a pinhole of focal length
  (size / 2) / tan(fovy / 2) px. Returns the pixel (x right, y down, pixel i
  spans [i, i + 1]) and the depth along the view direction (< 0: behind).
  """
  pos, xmat, fovy = _head_camera(scene, qpos)
  assert fovy == pytest.approx(humanoid.HEAD_CAMERA_FOVY)
  p = xmat.T @ (point - pos)
  depth = -p[2]
  f = 0.5 * size / np.tan(0.5 * np.radians(fovy))
  return np.array([0.5 * size + f * p[0] / depth,
                   0.5 * size - f * p[1] / depth]), depth


def _yaw_quat(angle):
  return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def test_camera_looks_where_the_head_faces(gl, rest_qpos, humanoid_scene):
  """The rendered ball's centroid lies within 2 px of its pinhole projection
  through the head camera (from mj_forward, not the renderer) at rest, with
  the root turned, and with the neck turned and nodded, and it moves the way
  the head turns."""
  import mujoco
  from egokin.model import smpl_constants as C
  from egokin import rotations as rot
  m = humanoid_scene.model
  d = mujoco.MjData(m)
  d.qpos[:] = m.qpos0
  mujoco.mj_kinematics(m, d)
  head = d.xpos[humanoid_scene.ids.body[C.HEAD_ID]].copy()
  ball = head + 2.0 * np.asarray(rot.FORWARD)  # 2 m ahead at head height
  scene = _red_ball_scene(rest_qpos[:2], ball)
  adr = lambda joint: scene.model.jnt_qposadr[mujoco.mj_name2id(
      scene.model, mujoco.mjtObj.mjOBJ_JOINT, joint)]
  poses = {"rest": rest_qpos.copy()}
  for name, (i, value) in {
      "root_right": (slice(3, 7), _yaw_quat(-0.4)),  # heading -0.4 rad
      "neck_left": (adr("Neck_z"), 0.55),  # head turned 0.55 rad to its left
      "neck_down": (adr("Neck_x"), 0.3),  # head nodded 0.3 rad down
      "behind": (slice(3, 7), _yaw_quat(np.pi))}.items():
    poses[name] = rest_qpos.copy()
    poses[name][i] = value
  size = 96
  ego, _ = render.render_take(
      scene, render.Take("t", np.stack(list(poses.values()))), size, size)
  got, want = {}, {}
  for (name, q), img in zip(poses.items(), ego):
    want[name], depth = _ego_projection(scene, q, ball, size)
    mask = _red_mask(img)
    if name == "behind":
      assert depth < 0 and mask.sum() == 0
      continue
    assert depth > 1.0 and mask.sum() > 30, (name, depth, mask.sum())
    got[name] = _centroid(mask)
    assert np.abs(got[name] - want[name]).max() < 2.0, (
        name, got[name], want[name])
  for pos in (got, want):
    rest = pos["rest"]
    # Ahead, and above the centre: the camera is pitched down 15 deg.
    assert abs(rest[0] - size / 2) < 1.0 and rest[1] < size / 2 - 5, pos
    # Image right is the wearer's right (world -x at heading 0): turning to
    # the right moves what is ahead left in the image, turning left moves it
    # right; nodding down moves it up.
    du = {k: v - rest for k, v in pos.items()}
    assert du["root_right"][0] < -10 and abs(du["root_right"][1]) < 2, pos
    assert du["neck_left"][0] > 10 and abs(du["neck_left"][1]) < 2, pos
    assert du["neck_down"][1] < -10 and abs(du["neck_down"][0]) < 2, pos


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


def _poster_scene(tmp_path):
  """A textured room with, 2 m ahead of the wearer (world y = -2, facing
  +y), a 5 x 4 m wall of smooth random texture (aperiodic, so flow has no
  period to alias to, unlike a checker)."""
  textured = render.Palette(
      "test", ("checker",), ("checker",), (0.0, 1.0), (0.3, 0.8), (0.2, 1.0),
      (0, 0), (2, 2), (0.5, 0.5), 0.0, 1.0)
  rng = np.random.default_rng(0)
  noise = cv2.GaussianBlur(rng.uniform(0, 255, (256, 256)).astype(np.float32),
                           (0, 0), 2.0)
  noise = ((noise - noise.min()) / np.ptp(noise) * 255).astype(np.uint8)
  png = tmp_path / "poster.png"
  cv2.imwrite(str(png), np.repeat(noise[..., None], 3, -1))
  root = ET.fromstring(render.visual_scene_xml(
      seed=2, domain=textured, keep_out_xy=np.zeros((1, 2))))
  ET.SubElement(root.find("asset"), "texture", name="poster", type="2d",
                file=str(png))
  ET.SubElement(root.find("asset"), "material", name="poster",
                texture="poster", emission="0.5")
  ET.SubElement(root.find("worldbody"), "geom", name="poster", type="plane",
                size="2.5 2 0.1", pos="0 -2 1.5", zaxis="0 1 0",
                material="poster", contype="0", conaffinity="0")
  return render.compile_scene(ET.tostring(root, encoding="unicode"))


@pytest.mark.parametrize("move", ["+x", "-x", "forward"])
def test_rendered_translation_flow_direction(gl, rest_qpos, tmp_path, move):
  """Flow of a rendered camera step: sideways translation, uniform flow of
  the step's sign; forward, flow expanding from the image centre.

  The egocentric camera's x axis (image right) is world -x at the default
  heading (humanoid.HEAD_CAMERA xyaxes = (-1, 0, 0, ...), facing -y). A
  camera step of +x world is a step of -x in camera axes, so static points
  shift by +x in camera axes: image flow dx > 0, dy ~ 0 (and -x: dx < 0).
  "forward" steps 0.15 m along the camera's view axis (-z of cam_xmat, so
  pitched down 15 deg) toward the wall ~1.9 m away: the focus of expansion is
  the image centre and points flow away from it (~8% expansion, ~2 px at a
  quarter of the image from the centre).
  """
  assert humanoid._camera_xyaxes(15.0).split()[:3] == ["-1", "0", "0"]
  scene = _poster_scene(tmp_path)
  qpos = np.stack([rest_qpos, rest_qpos])
  if move == "forward":
    view = -_head_camera(scene, rest_qpos)[1][:, 2]
    assert view[1] < -0.9 and view[2] < 0  # ahead (-y), a little down
    qpos[1, :3] += 0.15 * view
  else:
    qpos[1, 0] += 0.15 if move == "+x" else -0.15
  size = 96
  h = size // 2
  ego, _ = render.render_take(scene, render.Take("t", qpos), size, size)
  for method in ("dis", "farneback"):
    f = flow_lib.compute_flow(ego, flow_lib.FlowConfig(method=method))[1]
    med = lambda a: float(np.median(a))
    got = dict(dx=med(f[..., 0]), dy=med(f[..., 1]),
               left_dx=med(f[:, :h, 0]), right_dx=med(f[:, h:, 0]),
               top_dy=med(f[:h, :, 1]), bottom_dy=med(f[h:, :, 1]))
    why = (method, move, got)
    if move == "forward":
      assert got["left_dx"] < -1.0 and got["right_dx"] > 1.0, why
      assert got["top_dy"] < -1.0 and got["bottom_dy"] > 1.0, why
      assert abs(got["dx"]) < 0.5 and abs(got["dy"]) < 0.5, why
    else:
      sign = 1.0 if move == "+x" else -1.0
      # ~48 px * 0.15 m / 1.9 m = 3.8 px, the same sign in both halves.
      for k in ("dx", "left_dx", "right_dx"):
        assert sign * got[k] > 2.0, why
      assert abs(got["dy"]) < 0.25 * abs(got["dx"]), why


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


def test_require_gl_fails_in_ci_and_skips_elsewhere(monkeypatch):
  def no_backend():
    raise render.RenderBackendError("none here")
  monkeypatch.setattr(render, "select_gl_backend", no_backend)
  monkeypatch.setenv("EGOKIN_REQUIRE_GL", "1")
  with pytest.raises(pytest.fail.Exception, match="none here"):
    require_gl()
  monkeypatch.delenv("EGOKIN_REQUIRE_GL")
  with pytest.raises(pytest.skip.Exception, match="none here"):
    require_gl()
