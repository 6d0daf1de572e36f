"""The demo: the shipped clip's files agree, the outputs, `egokin demo`."""

import json
import os
import sys
import types

import numpy as np
import pytest

from egokin import cli, demo, evaluation
from egokin.commands.metrics import load_sequence
from egokin.observe import camera, objects
from egokin.observe import video as video_lib


@pytest.fixture(scope="module")
def take():
  return demo.demo_take()


def test_shipped_clip_files_agree(take):
  files = demo.demo_files()
  assert sum(os.path.getsize(p) for p in files.values()) < 1_000_000
  n = take["qpos"].shape[0]
  assert n == 120  # 4 s at 30 fps
  info = video_lib.video_info(files["video"])
  assert info.src_frames == n and info.src_size == (128, 128)
  assert info.src_fps == pytest.approx(30.0)
  traj = camera.read_trajectory(files["camera"])
  np.testing.assert_allclose(np.diff(traj.time), 1 / 30, atol=1e-6)
  assert traj.pose.shape == (n, 7)
  tracks = objects.read_object_csv(files["object"])
  assert list(tracks) == ["chair"] and tracks["chair"].pose.shape == (n, 7)
  gt = load_sequence(files["ground_truth"])  # the `egokin metrics` reader
  assert gt["root"].shape == (n, 7) and gt["jpos"].shape == (n, 24, 3)
  np.testing.assert_allclose(gt["root"], take["qpos"][:, :7])
  # The camera estimate is close to, but not, the true head (VIO error).
  err = np.linalg.norm(traj.pose[:, :3] - gt["head"][:, :3], axis=-1)
  assert 0.0 < err.mean() < 0.3
  # The ground truth sits on the chair: the evaluation's sanity row.
  row = evaluation.evaluate_take(take["qpos"], take, take["obj_pose_gt"])
  assert row["success"] is True and row["action"] == "sit"
  assert row["mpjpe"] == 0.0 and row["penetration"] < 0.5


def test_make_demo_clip(tmp_path):
  files = demo.make_demo_clip(str(tmp_path), seed=1, size=32, seconds=0.3)
  info = video_lib.video_info(files["video"])
  assert info.src_frames == 9 and info.src_size == (32, 32)
  with np.load(files["ground_truth"]) as z:
    assert z["qpos"].shape == (9, 76) and str(z["object"]) == "chair"
  got = demo.demo_take(str(tmp_path))
  assert got["cam_pose"].shape == (9, 7) and got["obj_class"] == 0
  assert got["action_one_hot"][:, 0].all()


def test_write_demo_outputs(take, tmp_path):
  short = {k: (v[:10] if isinstance(v, np.ndarray) and v.ndim else v)
           for k, v in take.items()}
  est = np.array(short["qpos"])
  est[:, 1] += 0.1
  scores = evaluation.evaluate_take(est, short, short["obj_pose"])
  paths = demo.write_demo_outputs(
      str(tmp_path / "out"), short, {"qpos": est, "obj_pose": short["obj_pose"],
                                     "extra": np.arange(3)},
      scores, demo.demo_files()["video"], size=32)
  with np.load(paths["estimate"]) as z:
    np.testing.assert_allclose(z["qpos"], est)
    assert z["jpos"].shape == (10, 24, 3) and z["extra"].tolist() == [0, 1, 2]
  # estimate.npz is an `egokin metrics` prediction file.
  assert cli.main(["metrics", "--pred", paths["estimate"], "--gt",
                   demo.demo_files()["ground_truth"]]) == 2  # 10 vs 120 frames
  assert load_sequence(paths["estimate"])["root"].shape == (10, 7)
  saved = json.loads(open(paths["metrics"]).read())
  assert saved["root_error"] == pytest.approx(0.1, abs=1e-5)
  info = video_lib.video_info(paths["video"])
  assert info.src_frames == 10 and info.src_size == (96, 32)
  html = open(paths["page"]).read()
  assert 'src="side_by_side.mp4"' in html and "root_error" in html
  assert 'href="estimate.npz"' in html and os.path.isfile(paths["frames"])


def test_demo_command_says_what_is_missing(tmp_path, capsys, monkeypatch):
  monkeypatch.setitem(sys.modules, "egokin.estimate", None)  # import fails
  assert cli.main(["demo", "--out", str(tmp_path)]) == 2
  err = capsys.readouterr().err
  assert "egokin.estimate" in err and "estimate_video" in err
  assert not os.listdir(tmp_path)


def test_demo_command_with_an_estimator(tmp_path, capsys, monkeypatch):
  calls = []

  def estimate_video(video, camera_csv, obj, object_pose, models):
    calls.append((video, camera_csv, obj, object_pose, models))
    t = demo.demo_take()
    q = np.array(t["qpos"])
    q[:, 2] -= 0.02  # sunk 2 cm
    return {"qpos": q[:6], "obj_pose": t["obj_pose"][:6], "fell": True,
            "fall_frame": 4}

  fake = types.ModuleType("egokin.estimate")
  fake.estimate_video = estimate_video
  monkeypatch.setitem(sys.modules, "egokin.estimate", fake)
  short = {k: (v[:6] if isinstance(v, np.ndarray) and v.ndim else v)
           for k, v in demo.demo_take().items()}
  monkeypatch.setattr(demo, "demo_take", lambda directory=None: short)
  out = tmp_path / "out"
  assert cli.main(["demo", "--out", str(out), "--size", "32",
                   "--video-backend", "skeleton"]) == 0
  files = demo.demo_files()
  assert calls == [(files["video"], files["camera"], "chair", files["object"],
                    None)]
  scores = json.loads((out / "metrics.json").read_text())
  assert scores["root_error"] == pytest.approx(0.02, abs=1e-5)
  assert scores["penetration"] > 50  # 8-16 sole contacts 15 mm too deep
  # The estimator's fall reaches the metrics (a failed sit) and the page.
  assert scores["fell"] is True and scores["success"] is False
  assert "fell at frame 4" in (out / "index.html").read_text()
  assert video_lib.video_info(str(out / "side_by_side.mp4")).src_frames == 6
  assert "page: " in capsys.readouterr().out


def test_demo_source_has_the_encoders_features():
  """`egokin report` on the demo clip: the take carries the shipped
  encoder's features of ego.mp4, one row per ground-truth frame."""
  from egokin.features import extract
  src = demo.demo_source()
  t = src.data.takes[demo.DEMO_TAKE]
  enc = extract.load_encoder()
  feats = t["of_features"]
  assert feats.shape == (t["qpos"].shape[0], enc.config.embed_dim)
  assert np.all(np.isfinite(feats))
  assert float(np.std(feats, axis=0).max()) > 0.0  # they vary over time


def test_shipped_kinematic_policy_fits_the_shipped_encoder():
  """assets/kinpoly/sl loads (an `egokin export kinpoly` asset) and reads
  features of the shipped encoder's width."""
  from egokin.estimate import FALLBACK_KINPOLY
  from egokin.features import extract
  from egokin.train import kinpoly_sl
  policy, params, cfg = kinpoly_sl.load_kinpoly(FALLBACK_KINPOLY)
  assert cfg.policy.use_features
  assert cfg.policy.feature_dim == extract.load_encoder().config.embed_dim
  assert params["step"]["mean"].shape == (policy.input_size,)
  with open(os.path.join(FALLBACK_KINPOLY, "export.json")) as f:
    meta = json.load(f)
  assert meta["stage"] == "sl" and meta["eval"]["eval/mpjpe_mm"] < 60.0


@pytest.mark.parametrize("name", ["dyna", "dyna_full"])
def test_shipped_dyna_lineage_names_the_shipped_sl_export(name):
  """A shipped Alg. 2 policy's export.json names what it started from: the
  shipped Alg. 1 export (its "init"; "init_export" a copy of that folder's
  export.json) and the shipped controller."""
  from egokin.estimate import ASSETS, FALLBACK_KINPOLY
  with open(os.path.join(ASSETS, "kinpoly", name, "export.json")) as f:
    meta = json.load(f)
  with open(os.path.join(FALLBACK_KINPOLY, "export.json")) as f:
    sl = json.load(f)
  assert meta["stage"] == "dyna" and meta["step"] > 0
  assert meta["init"].endswith(os.path.join("assets", "kinpoly", "sl"))
  assert meta["uhc"].endswith(os.path.join("assets", "uhc"))
  assert meta["init_export"] == sl


@pytest.mark.slow
def test_shipped_kinematic_policy_on_the_demo_clip(take):
  """The shipped supervised policy, rolled out kinematically on the demo
  clip's inputs, stays near the ground truth (a sanity bound, not a
  benchmark: kinpoly-sl on the demo was 86.9 mm when it shipped)."""
  from egokin import metrics
  from egokin.report import methods
  from egokin.report.runner import _inputs
  methods.load_plugins()
  src = demo.demo_source()
  m = methods.make_method("kinpoly-sl", None)
  pred = m.predict(_inputs(src, demo.DEMO_TAKE, "test"))
  q = np.asarray(pred["qpos"])
  assert q.shape == take["qpos"].shape and np.all(np.isfinite(q))
  err = metrics.compute_all(demo.motion_arrays(q),
                            demo.motion_arrays(take["qpos"]))
  assert err["mpjpe"] < 150.0, err
