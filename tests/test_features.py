"""The flow-feature CNN: shapes, a loss that falls, checkpoint / resume,
`egokin features` on a rendered video, clear errors, dataset features.
Uses the tiny dataset of test_dataset.py (skipped without GL)."""

import argparse
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from egokin.features import extract
from egokin.features import model as model_lib
from egokin.features import train as train_lib
from test_dataset import tiny_dataset  # noqa: F401  (session fixture)

TINY = train_lib.FeatureConfig(widths=(4, 8), embed_dim=512, batch_size=8,
                               steps=4, log_every=2, checkpoint_every=2,
                               warmup_steps=1, infer_batch=16, mirror=True)


def test_forward_shapes():
  net = model_lib.make_model((4, 8), 512)
  for stack in (1, 2):
    x = jnp.zeros((5, 32, 32, 2 * stack))
    params = jax.jit(net.init)(jax.random.PRNGKey(0), x)["params"]
    vel, phi = jax.jit(net.apply)({"params": params}, x)
    assert vel.shape == (5, 6) and phi.shape == (5, 512)
    assert np.all(np.isfinite(np.asarray(phi)))


def test_flow_window():
  np.testing.assert_array_equal(train_lib.flow_window(4, 1)[:, 0],
                                [1, 2, 3, 3])
  np.testing.assert_array_equal(train_lib.flow_window(4, 2),
                                [[0, 1], [1, 2], [2, 3], [3, 3]])


def test_loss_falls_on_a_tiny_batch():
  net = model_lib.make_model((4, 8), 32)
  x = jax.random.normal(jax.random.PRNGKey(1), (8, 16, 16, 2))
  y = jax.random.normal(jax.random.PRNGKey(2), (8, 6))
  params = jax.jit(net.init)(jax.random.PRNGKey(0), x)["params"]
  opt = optax.adam(3e-3)
  opt_state = opt.init(params)

  @jax.jit
  def step(params, opt_state):
    loss, g = jax.value_and_grad(train_lib.compute_loss)(params, net, x, y)
    u, opt_state = opt.update(g, opt_state)
    return optax.apply_updates(params, u), opt_state, loss

  losses = []
  for _ in range(40):
    params, opt_state, loss = step(params, opt_state)
    losses.append(float(loss))
  assert losses[-1] < 0.5 * losses[0], losses


def test_baselines_and_rmse():
  data = train_lib.FlowData(
      flows=np.zeros((4, 2, 2, 2), np.float16), windows=np.zeros((4, 1)),
      targets=np.array([[1.0] * 6, [2.0] * 6, [5.0] * 6, [7.0] * 6]),
      take=np.array([0, 0, 1, 1]), frame=np.array([0, 1, 0, 1]),
      names=("a", "b"), camera=np.arange(24.0).reshape(4, 6))
  b = train_lib.baseline_predictions(data, np.full(6, 3.0))
  np.testing.assert_array_equal(b["constant_velocity"][:, 0], [1, 1, 5, 5])
  np.testing.assert_array_equal(b["camera_velocity"][:, 0], [0, 6, 12, 18])
  np.testing.assert_array_equal(b["camera_constant_velocity"][:, 0],
                                [0, 0, 12, 12])
  no_cam = train_lib.baseline_predictions(data._replace(camera=None),
                                          np.full(6, 3.0))
  assert "camera_velocity" not in no_cam
  r = train_lib.compute_rmse(b["constant_velocity"], data.targets,
                             np.full(6, 2.0))
  assert r["linear"] == pytest.approx(np.sqrt((1 + 4) / 4))
  assert r["standardized"] == pytest.approx(np.sqrt((1 + 4) / 4) / 2)


def test_mirror_example_flips_columns_and_u():
  h, w = 3, 4
  u = np.tile(np.arange(w, dtype=np.float32), (h, 1))  # u = column index
  x = np.stack([u, u + 10, u + 20, u + 30], -1)[None]  # (1, H, W, 2 stacks)
  v = np.arange(1.0, 7.0, dtype=np.float32)[None]
  xm, vm = train_lib.mirror_example(jnp.asarray(x), jnp.asarray(v))
  xm = np.asarray(xm)
  np.testing.assert_array_equal(xm[0, :, 0, 0], -(w - 1) * np.ones(h))
  np.testing.assert_array_equal(xm[0, 1, :, 0], -u[1, ::-1])
  np.testing.assert_array_equal(xm[0, 1, :, 1], u[1, ::-1] + 10)
  np.testing.assert_array_equal(xm[0, 1, :, 2], -(u[1, ::-1] + 20))
  np.testing.assert_array_equal(np.asarray(vm)[0], [-1, 2, 3, 4, -5, -6])
  x2, v2 = train_lib.mirror_example(jnp.asarray(xm), vm)
  np.testing.assert_array_equal(np.asarray(x2), x)
  np.testing.assert_array_equal(np.asarray(v2), v)


def test_mirror_sign_matches_a_mirrored_trajectory():
  # Mirror a random head trajectory in the world's x = 0 plane: positions
  # (x, y, z) -> (-x, y, z), rotations R -> M R M (quaternion (w, x, -y, -z)).
  # head_velocities of the mirrored motion must be the original's times
  # MIRROR_SIGN: lateral velocity, roll rate and yaw rate flip.
  from scipy.spatial.transform import Rotation
  from egokin.observe import camera as camera_lib
  rng = np.random.default_rng(0)
  n = 40
  pos = np.cumsum(rng.normal(0, 0.02, (n, 3)), 0) + [0, 0, 1.6]
  rv = np.cumsum(rng.normal(0, 0.05, (n, 3)), 0)
  quat = Rotation.from_rotvec(rv).as_quat()[:, [3, 0, 1, 2]]  # wxyz
  pose = np.concatenate([pos, quat], -1)
  mirrored = pose * np.array([-1, 1, 1, 1, 1, -1, -1])
  v = camera_lib.head_velocities(pose)
  vm = camera_lib.head_velocities(mirrored)
  np.testing.assert_allclose(vm, v * train_lib.MIRROR_SIGN, atol=2e-5)


def test_config_json_and_overrides(tmp_path):
  cfg = train_lib.apply_overrides(
      TINY, ["widths=8,16,32", "learning_rate=2e-3", "flow_width=none"])
  assert cfg.widths == (8, 16, 32) and cfg.learning_rate == 2e-3
  train_lib.save_config(str(tmp_path / "c.json"), cfg)
  assert train_lib.load_config(str(tmp_path / "c.json")) == cfg
  with pytest.raises(ValueError, match="unknown field"):
    train_lib.apply_overrides(TINY, ["lr=1"])
  with pytest.raises(ValueError, match="expected a value of type int"):
    train_lib.apply_overrides(TINY, ["steps=many"])


def test_camera_window_index():
  # Two takes (frames 0-2 and 0-1), windows of 3 intervals, oldest first,
  # clamped at each take's frame 0.
  rows = train_lib.camera_window_index(np.array([0, 1, 2, 0, 1]), 3)
  np.testing.assert_array_equal(
      rows, [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 3, 3], [3, 3, 4]])
  np.testing.assert_array_equal(
      train_lib.camera_window_index(np.array([0, 1]), 1), [[0], [1]])
  # Two intervals up to the current one and two after it, clamped at each
  # take's last frame too (takes of 3 and 2 frames).
  rows = train_lib.camera_window_index(np.array([0, 1, 2, 0, 1]), 2, 2)
  np.testing.assert_array_equal(
      rows, [[0, 0, 1, 2], [0, 1, 2, 2], [1, 2, 2, 2],
             [3, 3, 4, 4], [3, 4, 4, 4]])


def test_camera_lookahead_needs_a_camera_window():
  assert train_lib.FeatureConfig(camera_window=8,
                                 camera_lookahead=4).camera_intervals == 12
  assert train_lib.FeatureConfig().camera_intervals == 0
  with pytest.raises(ValueError, match="camera_lookahead needs"):
    train_lib.FeatureConfig(camera_lookahead=2)
  with pytest.raises(ValueError, match=">= 0"):
    train_lib.FeatureConfig(camera_window=2, camera_lookahead=-1)


def test_camera_input_standardizes_and_mirrors():
  stats = train_lib.Stats(np.arange(6.0, dtype=np.float32),
                          np.full(6, 2.0, np.float32), np.float32(1))
  camera = np.array([[1.0] * 6, [3.0] * 6], np.float32)
  x = np.asarray(train_lib.camera_input(camera, np.array([[0, 1]]), stats))
  want = np.concatenate([(1.0 - np.arange(6)) / 2, (3.0 - np.arange(6)) / 2])
  np.testing.assert_allclose(x, want[None], rtol=1e-6)
  sign = train_lib.MIRROR_SIGN[None]
  xm = np.asarray(train_lib.camera_input(camera, np.array([[1, 1]]), stats,
                                         sign))
  v = 3.0 * train_lib.MIRROR_SIGN
  np.testing.assert_allclose(xm[0, :6], (v - np.arange(6)) / 2, rtol=1e-6)


def test_camera_filter_recovers_a_linear_track_model():
  rng = np.random.default_rng(0)
  cam = rng.normal(size=(60, 6)).astype(np.float32)
  frame = np.concatenate([np.arange(30), np.arange(30)])
  rows = train_lib.camera_window_index(frame, 2)
  # head velocity = 0.5 * (current + previous interval) + 1
  targets = 0.5 * cam[rows].sum(1) + 1.0
  data = train_lib.FlowData(np.zeros((60, 2, 2, 2), np.float16),
                            np.zeros((60, 1), np.int32), targets,
                            np.repeat([0, 1], 30).astype(np.int32), frame,
                            ("a", "b"),
                            cam)
  f = train_lib.fit_camera_filter(data, 2, ridge=0.0)
  np.testing.assert_allclose(train_lib.apply_camera_filter(f, data), targets,
                             atol=1e-4)
  assert train_lib.fit_camera_filter(data._replace(camera=None), 2) is None
  # A target that needs the next interval: only a filter that looks ahead
  # fits it (the causal one cannot; the takes' last frames, where the window
  # is clamped, are left out of the check).
  ahead = train_lib.camera_window_index(frame, 1, 1)
  later = cam[ahead[:, 1]] - 2.0
  f1 = train_lib.fit_camera_filter(data._replace(targets=later), 1, 1,
                                   ridge=0.0)
  np.testing.assert_allclose(
      train_lib.apply_camera_filter(f1, data._replace(targets=later)), later,
      atol=1e-4)
  f0 = train_lib.fit_camera_filter(data._replace(targets=later), 2,
                                   ridge=0.0)
  inner = frame < 29
  err = train_lib.apply_camera_filter(f0, data)[inner] - later[inner]
  assert np.sqrt(np.mean(err ** 2)) > 0.5


def test_camera_branch_is_what_fits_a_camera_target():
  """Target = the camera input, flow = fresh noise: only the fused network
  can fit it (a flow-only one stays at the target's variance)."""
  def final_loss(camera_dim):
    net = model_lib.make_model((4, 8), 32, camera_dim=camera_dim)
    x0 = jnp.zeros((16, 8, 8, 2))
    c0 = jnp.zeros((16, 6)) if camera_dim else None
    params = net.init(jax.random.PRNGKey(0), x0, c0)["params"]
    opt = optax.adam(1e-2)

    @jax.jit
    def step(carry, key):
      params, opt_state = carry
      kx, kc = jax.random.split(key)
      x = jax.random.normal(kx, (16, 8, 8, 2))
      c = jax.random.normal(kc, (16, 6))
      loss, g = jax.value_and_grad(train_lib.compute_loss)(
          params, net, x, c, c if camera_dim else None)
      u, opt_state = opt.update(g, opt_state)
      return (optax.apply_updates(params, u), opt_state), loss

    carry = (params, opt.init(params))
    losses = []
    for key in jax.random.split(jax.random.PRNGKey(1), 150):
      carry, loss = step(carry, key)
      losses.append(float(loss))
    return float(np.mean(losses[-20:]))

  fused, flow_only = final_loss(6), final_loss(0)
  assert fused < 0.2, fused
  assert flow_only > 0.7, flow_only
  net = model_lib.make_model((4, 8), 32, camera_dim=6)
  with pytest.raises(ValueError, match=r"camera input of shape \(B, 6\)"):
    net.init(jax.random.PRNGKey(0), jnp.zeros((1, 8, 8, 2)))


@pytest.fixture(scope="module")
def trained_run(tiny_dataset, tmp_path_factory):
  out = str(tmp_path_factory.mktemp("features") / "run")
  ev = train_lib.train(TINY, tiny_dataset, out, progress=False)
  return out, ev


def test_train_writes_checkpoints_and_eval(trained_run):
  out, ev = trained_run
  assert ev["step"] == 4
  assert train_lib.latest_step(out) == 4
  assert os.path.isfile(os.path.join(out, "config.json"))
  assert os.path.isfile(os.path.join(out, "eval.json"))
  assert os.listdir(os.path.join(out, "tb"))
  for k in ("cnn",) + train_lib.BASELINES:  # the tiny takes have cam_vels
    assert np.isfinite(ev[k]["standardized"])
  assert ev["takes"] == ["crouch-02"]
  saved = train_lib.load_config(os.path.join(out, "config.json"))
  assert saved.flow_width == 32 and saved.flow_method == "dis"


def test_eval_features_reproduces_the_runs_eval(trained_run, tiny_dataset,
                                                tmp_path, capsys):
  """`egokin eval features` on the run's own test split gives the numbers
  its training wrote to eval.json (same checkpoint, statistics, baselines)."""
  from egokin import cli
  out, ev = trained_run
  got = train_lib.evaluate_checkpoint(out, tiny_dataset, progress=False)
  assert got["step"] == ev["step"] and got["takes"] == ev["takes"]
  assert got["frames"] == ev["frames"]
  for k in ("cnn",) + train_lib.BASELINES:
    for unit in ("linear", "angular", "standardized"):
      assert got[k][unit] == pytest.approx(ev[k][unit], rel=1e-5), (k, unit)
  js = str(tmp_path / "ev.json")
  assert cli.main(["eval", "features", "--checkpoint", out, "--data",
                   tiny_dataset, "--quiet", "--json", js]) == 0
  printed = capsys.readouterr().out
  assert "constant_velocity" in printed and "cnn" in printed
  with open(js) as f:
    assert json.load(f)["cnn"]["standardized"] == pytest.approx(
        ev["cnn"]["standardized"], rel=1e-5)
  assert cli.main(["eval", "features", "--checkpoint",
                   str(tmp_path / "none"), "--data", tiny_dataset]) == 2
  assert "no such checkpoint directory" in capsys.readouterr().err


def test_resume_continues_from_saved_step(trained_run, tiny_dataset,
                                          tmp_path):
  full, _ = trained_run
  half = str(tmp_path / "half")
  train_lib.train(dataclasses.replace(TINY, steps=2), tiny_dataset, half,
                  progress=False)
  assert train_lib.latest_step(half) == 2
  with pytest.raises(ValueError, match="--resume"):
    train_lib.train(TINY, tiny_dataset, half, progress=False)
  ev = train_lib.train(TINY, tiny_dataset, half, resume=half, progress=False)
  assert ev["step"] == 4
  a = train_lib.restore_checkpoint(full)
  b = train_lib.restore_checkpoint(half)
  assert int(a["step"]) == int(b["step"]) == 4
  jax.tree.map(np.testing.assert_array_equal, a["params"], b["params"])


def _features_parser():
  from egokin.commands import features as cmd
  parser = argparse.ArgumentParser()
  sub = parser.add_subparsers(dest="command")
  cmd.register(sub)
  return parser


def test_features_cli_on_rendered_video(trained_run, tiny_dataset, tmp_path):
  from egokin import dataset
  from egokin.observe import video
  run, _ = trained_run
  _, manifest = dataset.load_dataset(tiny_dataset)
  files = manifest.takes["crouch-02"]
  out = tmp_path / "take.npz"
  args = _features_parser().parse_args(
      ["features", files.video, "--camera", files.camera, "--checkpoint", run,
       "--out", str(out)])
  assert args.func(args) == 0
  with np.load(out) as z:
    n = video.read_video(files.video, fps=30).shape[0]
    assert z["features"].shape == (n, 512)
    assert z["head_vels_pred"].shape == (n, 6)
    assert z["camera_pose"].shape == (n, 7)
  enc = extract.load_encoder(run)
  phi, _ = extract.encode_flow(enc, dataset.take_flow(files))
  with np.load(out) as z:  # same flow settings as the dataset's
    np.testing.assert_allclose(z["features"], phi, atol=1e-3)


def test_features_cli_on_a_folder_of_videos(trained_run, tiny_dataset,
                                            tmp_path):
  """A folder of videos (and one given beside it) gives one npz per video,
  equal to the single-video command's, with each video's camera track read
  from the --camera folder by name and the flows cached."""
  import shutil
  from egokin import dataset
  run, _ = trained_run
  _, manifest = dataset.load_dataset(tiny_dataset)
  vids, cams = tmp_path / "vids", tmp_path / "cams"
  vids.mkdir()
  cams.mkdir()
  names = ("walk-00", "crouch-02")
  for n in names:
    shutil.copy(manifest.takes[n].camera, cams / f"{n}.csv")
  shutil.copy(manifest.takes[names[0]].video, vids / f"{names[0]}.mp4")
  (vids / "notes.txt").write_text("not a video, not listed\n")
  other = tmp_path / f"{names[1]}.mp4"
  shutil.copy(manifest.takes[names[1]].video, other)
  out, cache = tmp_path / "out", tmp_path / "flows"
  parser = _features_parser()
  args = parser.parse_args(["features", str(vids), str(other), "--camera",
                            str(cams), "--checkpoint", run, "--out", str(out),
                            "--flow-cache", str(cache)])
  assert args.func(args) == 0
  assert sorted(os.listdir(out)) == sorted(f"{n}.npz" for n in names)
  assert len(os.listdir(cache)) == 2
  one = tmp_path / "one.npz"
  args = parser.parse_args(["features", str(other), "--camera",
                            str(cams / f"{names[1]}.csv"), "--checkpoint", run,
                            "--out", str(one)])
  assert args.func(args) == 0
  with np.load(one) as a, np.load(out / f"{names[1]}.npz") as b:
    np.testing.assert_array_equal(a["features"], b["features"])
    np.testing.assert_array_equal(a["camera_pose"], b["camera_pose"])
  os.remove(cams / f"{names[1]}.csv")
  args = parser.parse_args(["features", str(vids), str(other), "--camera",
                            str(cams), "--checkpoint", run, "--out", str(out)])
  with pytest.raises(FileNotFoundError, match=f"{names[1]}.csv"):
    args.func(args)
  args = parser.parse_args(["features", str(vids), "--camera",
                            str(cams / f"{names[0]}.csv"), "--checkpoint",
                            run, "--out", str(out)])
  with pytest.raises(ValueError, match="a folder of <video name>.csv"):
    args.func(args)
  from egokin.observe import video as video_lib
  shutil.copy(other, vids / f"{names[1]}.mp4")
  with pytest.raises(ValueError, match=f"two videos named '{names[1]}'"):
    video_lib.list_videos([vids, other])
  with pytest.raises(ValueError, match="no video file"):
    video_lib.list_videos([cams])


def test_features_errors(trained_run, tmp_path):
  run, _ = trained_run
  parser = _features_parser()
  missing = str(tmp_path / "missing.mp4")
  args = parser.parse_args(["features", missing, "--checkpoint", run,
                            "--out", str(tmp_path / "a.npz")])
  with pytest.raises(FileNotFoundError, match="missing.mp4"):
    args.func(args)
  text = tmp_path / "notes.mp4"
  text.write_text("not a video\n")
  args = parser.parse_args(["features", str(text), "--checkpoint", run,
                            "--out", str(tmp_path / "a.npz")])
  with pytest.raises(ValueError, match="notes.mp4.*cannot be read"):
    args.func(args)
  with pytest.raises(FileNotFoundError, match="nockpt"):
    extract.load_encoder(str(tmp_path / "nockpt"))
  os.makedirs(tmp_path / "empty")
  with pytest.raises(FileNotFoundError, match="config.json"):
    extract.load_encoder(str(tmp_path / "empty"))


def test_dataset_features_and_export(trained_run, tiny_dataset, tmp_path):
  from egokin import dataset
  run, _ = trained_run
  from egokin.commands import export as export_cmd
  parser = argparse.ArgumentParser()
  export_cmd.register(parser.add_subparsers(dest="command"))
  exported = str(tmp_path / "export")
  args = parser.parse_args(["export", "features", "--run", run,
                            "--out", exported])
  assert args.func(args) == 0
  assert "opt_state" not in train_lib.restore_checkpoint(exported)
  enc = extract.load_encoder(exported)
  assert enc.step == 4
  wide = dataclasses.replace(enc, config=dataclasses.replace(
      enc.config, flow_width=2 * enc.config.flow_width))
  with pytest.raises(ValueError, match=r"export: .*flow_width.*flow width="):
    extract.write_dataset_features(tiny_dataset, wide, progress=False)
  path = extract.write_dataset_features(tiny_dataset, enc, progress=False)
  ds, manifest = dataset.load_dataset(tiny_dataset)
  assert manifest.features == path
  os.remove(path)  # and through the command
  args = _features_parser().parse_args(["features", "--dataset", tiny_dataset,
                                        "--checkpoint", exported])
  assert args.func(args) == 0
  ds, manifest = dataset.load_dataset(tiny_dataset)
  assert manifest.features == path and os.path.isfile(path)
  for take in ds.takes.values():
    assert take["of_features"].shape == (take["qpos"].shape[0], 512)


def test_camera_fused_encoder(tiny_dataset, tmp_path):
  """A camera_window encoder trains on the takes' cam_vels, refuses to run
  without a camera track, sees exactly its window of the track (3 intervals
  up to the current one and 1 after it) and reads one from
  `egokin features --camera`."""
  from egokin import dataset
  from egokin.observe import camera as camera_lib
  config = dataclasses.replace(TINY, steps=2, camera_window=3,
                               camera_lookahead=1)
  run = str(tmp_path / "fused")
  ev = train_lib.train(config, tiny_dataset, run, progress=False)
  assert np.isfinite(ev["cnn"]["standardized"])
  enc = extract.load_encoder(run)
  assert enc.config.camera_window == 3 and enc.config.camera_lookahead == 1
  ds, manifest = dataset.load_dataset(tiny_dataset)
  files = manifest.takes["crouch-02"]
  flow = dataset.take_flow(files)
  with pytest.raises(ValueError, match="camera_window=3.*--camera"):
    extract.encode_flow(enc, flow)
  cam = np.asarray(ds.takes["crouch-02"]["cam_vels"], np.float32)
  phi, vel = extract.encode_flow(enc, flow, cam)
  assert phi.shape == (flow.shape[0], 512) and vel.shape == (flow.shape[0], 6)
  k = 6  # the track's interval k is in the windows of frames k-1 .. k+2
  bumped = cam.copy()
  bumped[k] += 1.0
  phi2, _ = extract.encode_flow(enc, flow, bumped)
  changed = np.max(np.abs(phi2 - phi), axis=1) > 1e-5
  np.testing.assert_array_equal(np.flatnonzero(changed),
                                np.arange(k - 1, k + 3))
  with pytest.raises(ValueError, match="video has"):
    extract.encode_flow(enc, flow, cam[: flow.shape[0] // 2])
  out = tmp_path / "take.npz"
  args = _features_parser().parse_args(
      ["features", files.video, "--camera", files.camera, "--checkpoint", run,
       "--out", str(out)])
  assert args.func(args) == 0
  track = camera_lib.head_velocities(
      camera_lib.read_trajectory(files.camera).pose)
  want, _ = extract.encode_flow(enc, flow, track)
  with np.load(out) as z:
    np.testing.assert_allclose(z["features"], want, atol=1e-3)


def test_shipped_camera_encoder():
  """assets/features_camera: the fused encoder FEATURES.md measures; its
  recorded held-out error beats the constant-velocity baseline's, and it
  runs only with a camera track."""
  path = os.path.join(os.path.dirname(extract.DEFAULT_CHECKPOINT),
                      "features_camera")
  enc = extract.load_encoder(path)
  assert enc.config.camera_window == 8 and enc.embed_dim == 512
  import json
  with open(os.path.join(path, "eval.json")) as f:
    ev = json.load(f)
  assert ev["step"] == 8000
  assert ev["cnn"]["standardized"] < ev["constant_velocity"]["standardized"]
  assert ev["cnn"]["angular"] < 0.5 * ev["constant_velocity"]["angular"]
  fc = enc.config.flow_config()
  flow = np.zeros((4, fc.height, fc.width, 2), np.float32)
  with pytest.raises(ValueError, match="camera_window=8"):
    extract.encode_flow(enc, flow)
  phi, vel = extract.encode_flow(enc, flow, np.zeros((4, 6), np.float32))
  assert phi.shape == (4, 512) and np.all(np.isfinite(vel))


def test_shipped_lookahead_encoder():
  """assets/features_camera_ahead: the offline encoder (8 track intervals
  up to the current one, 8 after it) FEATURES.md measures; its recorded
  held-out error beats the ground-truth constant-velocity baseline on all
  three scores, and its features of frame t read the track up to t + 8."""
  path = os.path.join(os.path.dirname(extract.DEFAULT_CHECKPOINT),
                      "features_camera_ahead")
  enc = extract.load_encoder(path)
  assert (enc.config.camera_window, enc.config.camera_lookahead) == (8, 8)
  import json
  with open(os.path.join(path, "eval.json")) as f:
    ev = json.load(f)
  cv = ev["constant_velocity"]
  assert ev["step"] == 4000 and ev["frames"] == 9128
  assert ev["cnn"]["standardized"] < 0.7 * cv["standardized"]
  assert ev["cnn"]["angular"] < 0.5 * cv["angular"]
  assert ev["cnn"]["linear"] < cv["linear"]
  fc = enc.config.flow_config()
  n = 24
  flow = np.zeros((n, fc.height, fc.width, 2), np.float32)
  cam = np.zeros((n, 6), np.float32)
  phi, _ = extract.encode_flow(enc, flow, cam)
  cam[20] = 0.5
  bumped, _ = extract.encode_flow(enc, flow, cam)
  changed = np.flatnonzero(np.max(np.abs(bumped - phi), axis=1) > 1e-6)
  np.testing.assert_array_equal(changed, np.arange(12, 24))
