"""egokin.report and `egokin report`: tables, plots, videos, page, registry.

A tiny dataset (2 takes of 12 frames, 32 px, rendered once per module) runs
through the command with ground-truth, uhc-replay (a small random controller
saved with `save_uhc`) and a registered test method; videos are 32 x 32
panels of 4 frames.
"""

import json
import os

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import require_gl

from egokin import cli, evaluation
from egokin.observe import render
from egokin.observe import video as video_lib
from egokin.report import methods, page, plots, runner, tables, videos

FRAMES = 12


def _require_gl() -> None:
  """Skips the test without a headless GL backend (EGL / OSMesa)."""
  require_gl()


def _clips():
  from egokin.motion import synthesize
  sit = synthesize("sit", seed=0, stand_up=False)
  z = sit.qpos[:, 2]
  seated = int(np.argmax(z < z.min() + 0.01))
  walk = synthesize("walk", seed=1, min_seconds=2, max_seconds=2)
  return [sit.slice(seated - 4, seated - 4 + FRAMES), walk.slice(0, FRAMES)]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
  from egokin.dataset import DatasetConfig, build_dataset
  from egokin.motion import library
  _require_gl()  # the dataset's videos are rendered
  lib = library.from_clips(_clips(), split=("test", "test"))
  out = tmp_path_factory.mktemp("data") / "tiny"
  build_dataset(lib, str(out), DatasetConfig(size=32), progress=False)
  return out


@pytest.fixture(scope="module")
def uhc_dir(tmp_path_factory):
  """A small random controller in the shipped format."""
  from egokin.policies import uhc as uhc_lib
  from egokin.policies.networks import MLP
  from egokin.train.normalize import init_normalizer
  obs = 661
  params = MLP((8,), 75, "tanh").init(jax.random.PRNGKey(0),
                                      jnp.zeros((1, obs)))
  params = jax.tree.map(lambda x: 0.01 * x, params)
  u = uhc_lib.UHC(params=params, normaliser=init_normalizer(obs),
                  hidden_sizes=(8,), activation="tanh", obs_clip=5.0,
                  normalize_observations=True, residual_force_scale=100.0,
                  residual_force_limit=100.0)
  path = tmp_path_factory.mktemp("uhc") / "controller"
  uhc_lib.save_uhc(str(path), u)
  return path


def _noisy_factory(checkpoint):
  """A kinematic test method: the ground truth 5 cm to the side."""
  def predict(inputs):
    q = np.array(inputs.take["qpos"], np.float64)
    q[:, 0] += 0.05
    return {"qpos": q}
  return methods.Method("noisy-test", predict, checkpoints=(checkpoint or
                                                             "none",),
                        table="ablation", simulated=False)


def _missing_factory(checkpoint):
  raise methods.MethodUnavailable("no checkpoint at nowhere/")


SEEN_RUNS = []


def _flaky_factory(checkpoint, name="flaky-test"):
  """A repeatable simulated test method: the ground truth, but the humanoid
  "falls" in run 1 of every take. "twin-test" is the same method under
  another name (`Method.same_as`)."""
  def predict(inputs):
    SEEN_RUNS.append((inputs.name, inputs.run, inputs.perturb))
    return {"qpos": np.array(inputs.take["qpos"], np.float64),
            "fell": inputs.run == 1, "resets": 0}
  return methods.Method(name, predict, table="main", simulated=True,
                        repeatable=True, same_as="flaky")


methods.register_method("noisy-test", _noisy_factory, replace=True)
methods.register_method("missing-test", _missing_factory, replace=True)
methods.register_method("flaky-test", _flaky_factory, replace=True)
methods.register_method(
    "twin-test", lambda c: _flaky_factory(c, "twin-test"), replace=True)


# ---------------------------------------------------------------------------
# Tables.


SUMMARY = {"takes": 3, "success_rate": 0.5, "root_error": 0.2051,
           "cam_error": 0.3, "mpjpe": 40.44, "accel_error": 7.061,
           "foot_skating": 2.468, "penetration": 0.694,
           "per_class": {"sit": {"takes": 2, "success_rate": 0.5},
                         "push": {"takes": 1, "success_rate": None}}}


def test_table1_markdown_and_html():
  rows = [tables.TableRow("kinpoly", SUMMARY, True),
          tables.TableRow("posereg", {**SUMMARY, "cam_error": None}, False)]
  t = tables.results_table(rows, "Table 1: x")
  md = tables.to_markdown(t)
  assert ("| kinpoly | 50.0 | 0.205 | 0.300 | 40.4 | 7.06 | 2.47 | 0.69 | 3 |"
          in md)
  # Not simulated: no S_inter, as the paper's kinematic rows; None -> "-".
  assert "| posereg | - | 0.205 | - | 40.4 |" in md
  html = tables.to_html(t)
  assert "<caption>Table 1: x</caption>" in html
  assert html.count("<tr>") == 3 and "<td>40.4</td>" in html
  per = tables.to_markdown(tables.per_class_table(rows, "per class"))
  assert "| kinpoly | 50.0 (2) | - | - | - | - | 50.0 |" in per
  assert "| locomotion (%) | all (%) |" in per
  assert "| posereg | - | - | - | - | - |" in per


def test_html_escapes():
  t = tables.Table("a<b", ("x&y",), (("<script>",),))
  html = tables.to_html(t)
  assert "<script>" not in html and "&lt;script&gt;" in html


# ---------------------------------------------------------------------------
# Plots and pages.


def test_training_curves_from_metrics_jsonl(tmp_path):
  run = tmp_path / "run"
  run.mkdir()
  rows = [{"member": m, "iteration": i, "episode/return": float(i * (m + 1)),
           "loss/total": 1.0 / i, "note": "text"}
          for m in range(2) for i in range(1, 6)]
  (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
  assert plots.curve_keys(rows) == ["episode/return", "loss/total"]
  png = plots.training_curves(str(run), str(tmp_path / "p" / "curves.png"))
  img = cv2.imread(png)
  assert img is not None and img.shape[1] == 800  # 2 panels x 4 in x 100 dpi
  with pytest.raises(ValueError, match="not logged"):
    plots.curve_keys(rows, ["nope"])
  (run / "metrics.jsonl").write_text("{bad\n")
  with pytest.raises(ValueError, match="line 1"):
    plots.read_metrics_jsonl(str(run))


def test_success_bars(tmp_path):
  png = plots.success_bars({"a": SUMMARY, "b": SUMMARY},
                           str(tmp_path / "s.png"))
  assert cv2.imread(png) is not None


def test_page_links_are_relative(tmp_path):
  p = page.Page("t & u")
  p.image(str(tmp_path / "plots" / "a.png"), "cap")
  p.video(str(tmp_path / "videos" / "v.mp4"), "vid",
          poster=str(tmp_path / "videos" / "v.png"))
  p.video(str(tmp_path / "videos" / "w.mp4"), "web",
          web=str(tmp_path / "videos" / "w.webm"))
  text = open(p.write(str(tmp_path / "index.html"))).read()
  assert '<img src="plots/a.png"' in text
  assert 'src="videos/v.mp4"' in text and 'poster="videos/v.png"' in text
  # The WebM twin is offered first; the mp4v note only without one.
  assert ('<source src="videos/w.webm" type="video/webm"><source '
          'src="videos/w.mp4" type="video/mp4">') in text
  assert text.count("mp4v: if your browser") == 1
  assert "<title>t &amp; u</title>" in text and str(tmp_path) not in text


# ---------------------------------------------------------------------------
# Videos.


def _take():
  sit = _clips()[0]
  return (np.asarray(sit.qpos, np.float64),
          np.asarray(sit.obj_pose[:, 0], np.float64))


@pytest.mark.parametrize("backend", ["mujoco", "skeleton"])
def test_side_by_side_video(backend, tmp_path):
  if backend == "mujoco":
    _require_gl()
  qpos, chair = _take()
  pred = qpos.copy()
  pred[:, 0] += 0.3
  rec = videos.side_by_side_video(
      str(tmp_path / "v.mp4"), pred, qpos, obj="chair", gt_obj_pose=chair,
      size=32, max_frames=4, backend=backend)
  assert rec.backend == backend and rec.frames == 4
  info = video_lib.video_info(rec.path)
  assert info.src_frames == 4 and info.src_size == (96, 32)
  frames = video_lib.read_video(rec.path)
  assert frames.shape == (4, 32, 96, 3)
  # The estimate moved 0.3 m: its panel differs from the truth's.
  assert np.abs(frames[:, :, 32:64].astype(int)
                - frames[:, :, 64:].astype(int)).mean() > 1.0
  sheet = cv2.imread(rec.sheet)
  assert sheet.shape == (4 * 32, 96, 3)
  # The browsers' WebM twin holds the same frames (lossy codecs: close).
  if video_lib.can_write(".webm"):
    assert rec.web == str(tmp_path / "v.webm")
    web = video_lib.read_video(rec.web)
    assert web.shape == frames.shape
    assert np.abs(web.astype(int) - frames.astype(int)).mean() < 12
  else:
    assert rec.web is None


def test_skeleton_video_uses_the_input_video(tmp_path):
  qpos, _ = _take()
  src = tmp_path / "ego.mp4"
  with video_lib.video_writer(str(src), 30, (32, 32)) as write:
    for k in range(3):
      write(np.full((32, 32, 3), 200, np.uint8))
  rec = videos.side_by_side_video(str(tmp_path / "v.mp4"), qpos, None,
                                  ego_video=str(src), size=32, max_frames=5,
                                  backend="skeleton")
  frames = video_lib.read_video(rec.path)
  assert frames.shape == (5, 32, 96, 3)
  assert abs(frames[:, :, :32].mean() - 200) < 10  # the input, held
  assert frames[:, :, 64:].max() < 30  # no ground truth: black


# ---------------------------------------------------------------------------
# Registry.


def test_registry():
  names = methods.registered_methods()
  assert names[:2] == ("ground-truth", "uhc-replay")
  with pytest.raises(ValueError, match="registered already"):
    methods.register_method("ground-truth", _noisy_factory)
  with pytest.raises(KeyError, match="unknown method 'nope'"):
    methods.make_method("nope")
  with pytest.raises(methods.MethodUnavailable, match="nowhere"):
    methods.make_method("missing-test")
  with pytest.raises(methods.MethodUnavailable, match="no UHC at"):
    methods.make_method("uhc-replay", "/nonexistent/uhc")


def test_check_prediction_names_method_and_take():
  inputs = methods.TakeInputs("t1", {"qpos": np.zeros((5, 76))})
  with pytest.raises(ValueError, match="method 'm', take 't1'.*'qpos'"):
    methods.check_prediction("m", inputs, {"qpos": np.zeros((4, 76))})
  out = methods.check_prediction("m", inputs, {"qpos": np.zeros((5, 76))})
  assert out["obj_pose"] is None and out["fell"] is None
  assert out["resets"] == 0


# ---------------------------------------------------------------------------
# The command, end to end.


def test_report_command(data_dir, uhc_dir, tmp_path, capsys):
  out = tmp_path / "report"
  code = cli.main([
      "report", "--out", str(out), "--data", str(data_dir), "--methods",
      "ground-truth,uhc-replay,noisy-test,missing-test", "--checkpoint",
      f"uhc-replay={uhc_dir}", "--videos", "1", "--video-size", "32",
      "--video-frames", "4"])
  assert code == 0, capsys.readouterr().err
  res = json.loads((out / "results.json").read_text())
  assert res["methods"]["missing-test"]["status"] == "skipped"
  assert "nowhere" in res["methods"]["missing-test"]["reason"]
  assert res["methods"]["uhc-replay"]["checkpoints"] == [str(uhc_dir)]
  (entry,) = res["results"]
  assert entry["dataset"] == "tiny" and entry["split"] == "test"
  gt = entry["methods"]["ground-truth"]
  assert gt["summary"]["takes"] == 2 and gt["summary"]["mpjpe"] == 0.0
  assert gt["summary"]["per_class"]["sit"]["success_rate"] == 1.0
  noisy = entry["methods"]["noisy-test"]["summary"]
  assert noisy["global_mpjpe"] == pytest.approx(50.0, abs=1e-3)
  assert noisy["root_error"] == pytest.approx(0.05, abs=1e-5)
  uhc = entry["methods"]["uhc-replay"]
  assert uhc["checkpoints"] == [str(uhc_dir)] and uhc["errors"] == 0
  assert {r["take"] for r in uhc["rows"]} == set(entry["takes"])
  assert all(r["fell"] in (True, False) for r in uhc["rows"])
  for name in ("ground-truth", "uhc-replay", "noisy-test"):
    (v,) = entry["methods"][name]["videos"]
    info = video_lib.video_info(v["path"])
    assert info.src_frames == 4 and info.src_size == (96, 32)
    assert os.path.isfile(v["sheet"])
  md = (out / "report.md").read_text()
  assert "**Table 1: tiny / test (2 takes)**" in md
  assert "**Table 2 (ablations): tiny / test (2 takes)**" in md
  assert "| noisy-test | - | 0.050 |" in md
  assert "missing-test: SKIPPED, no checkpoint at nowhere/" in md
  html = (out / "report.html").read_text()
  assert "<caption>Table 1: tiny / test (2 takes)</caption>" in html
  assert "<td>ground-truth</td><td>100.0</td><td>0.000</td>" in html
  assert 'src="videos/' in html and 'href="results.json"' in html
  assert os.path.isfile(out / "plots" / "success_tiny_test.png")
  assert "Table 1: tiny / test" in capsys.readouterr().out


def test_report_repeats_closed_loops(data_dir, tmp_path, capsys):
  """--repeats runs the repeatable methods again with the run number and
  the perturbation, and reports S_inter's mean and spread over the runs."""
  SEEN_RUNS.clear()
  out = tmp_path / "report"
  code = cli.main(["report", "--out", str(out), "--data", str(data_dir),
                   "--methods", "ground-truth,flaky-test,twin-test",
                   "--videos", "0", "--repeats", "3", "--perturb", "1e-3"])
  assert code == 0, capsys.readouterr().err
  (entry,) = json.loads((out / "results.json").read_text())["results"]
  assert sorted({(r, p) for _, r, p in SEEN_RUNS}) == [
      (0, 0.0), (1, 1e-3), (2, 1e-3)]
  # twin-test predicts as flaky-test (same_as): it ran once, for both.
  assert len(SEEN_RUNS) == 3 * len(entry["takes"])
  twin = entry["methods"]["twin-test"]
  assert twin["same_as"] == "flaky-test"
  assert twin["rows"] == entry["methods"]["flaky-test"]["rows"]
  assert twin["repeats"] == entry["methods"]["flaky-test"]["repeats"]
  assert "- twin-test: the rows of flaky-test" in (
      out / "report.md").read_text()
  assert "repeats" not in entry["methods"]["ground-truth"]  # not repeatable
  rep = entry["methods"]["flaky-test"]["repeats"]
  # Only the sit take has an interaction: it succeeds in runs 0 and 2.
  assert rep["success_rate"] == [1.0, 0.0, 1.0]
  assert rep["success_mean"] == pytest.approx(2 / 3)
  assert rep["success_std"] == pytest.approx(np.sqrt(2) / 3)
  assert rep["per_class"]["sit"]["mean"] == pytest.approx(2 / 3)
  assert rep["falls"] == [0, 2, 0]
  # The tables keep run 0.
  assert entry["methods"]["flaky-test"]["summary"]["success_rate"] == 1.0
  md = (out / "report.md").read_text()
  assert "**S_inter over repeated runs: tiny / test (2 takes)**" in md
  assert "| flaky-test | 3 |" in md and "66.7 ± 47.1" in md
  assert "100, 0, 100" in md


def test_perturbed_start_is_seeded_and_keeps_run_0():
  q0 = np.linspace(0.0, 1.0, 76)
  take = methods.TakeInputs(name="a", take={}, run=0, perturb=1e-3)
  np.testing.assert_array_equal(methods.perturbed_start(q0, take), q0)
  r1 = methods.TakeInputs(name="a", take={}, run=1, perturb=1e-3)
  q1 = methods.perturbed_start(q0, r1)
  np.testing.assert_array_equal(q1[:7], q0[:7])  # the root is kept
  d = q1[7:] - q0[7:]
  assert 0.5e-3 < np.std(d) < 2e-3 and np.all(d != 0)
  np.testing.assert_array_equal(methods.perturbed_start(q0, r1), q1)
  other = methods.TakeInputs(name="b", take={}, run=1, perturb=1e-3)
  assert not np.array_equal(methods.perturbed_start(q0, other), q1)
  with pytest.raises(ValueError, match="repeats must be >= 1"):
    runner.ReportConfig(repeats=0)


def test_report_command_errors(tmp_path, capsys):
  assert cli.main(["report", "--out", str(tmp_path), "--methods", "nope"]) == 2
  assert "unknown method 'nope'" in capsys.readouterr().err
  assert cli.main(["report", "--out", str(tmp_path), "--checkpoint",
                   "uhc-replay"]) == 2
  assert "expected NAME=PATH" in capsys.readouterr().err


def test_evaluate_method_records_failures():
  def boom(inputs):
    raise RuntimeError("kaput")
  take = {"qpos": np.zeros((5, 76)), "head_pose": np.zeros((5, 7))}
  src = runner.Source("x", type("D", (), {"takes": {"t": take}})(),
                      type("M", (), {"takes": {}, "root": "."})())
  rows, kept = runner.evaluate_method(methods.Method("b", boom), src, "test",
                                      ["t"], keep=1)
  assert rows == [{"take": "t", "error": "RuntimeError: kaput"}]
  assert kept == [] and evaluation.summarize([])["takes"] == 0


def test_load_source_of_an_authors_pickle(tmp_path):
  from egokin import demo
  from egokin.motion import authors
  take = {k: v for k, v in demo.demo_take().items() if k != "name"}
  take = {k: (v[:8] if isinstance(v, np.ndarray) else v)
          for k, v in take.items()}
  take["head_vels"] = np.zeros((8, 6))  # required by the authors' layout
  take["obj_head_relative_poses"] = np.zeros((8, 7))
  pkl, meta = tmp_path / "data.pkl", tmp_path / "meta.json"
  authors.write_authors_dataset(str(pkl), {"sit-01": take}, str(meta),
                                train=[], test=["sit-01"])
  src = runner.load_source(f"{pkl},meta={meta}")
  assert src.label == "data" and src.data.test == ("sit-01",)
  with pytest.raises(ValueError, match="expected PATH"):
    runner.load_source(f"{pkl},metadata={meta}")


def test_video_falls_back_to_skeletons_without_gl(tmp_path, monkeypatch,
                                                  capsys):
  def no_gl():
    raise render.RenderBackendError("no EGL here")
  monkeypatch.setattr(render, "select_gl_backend", no_gl)
  videos._say_once.cache_clear()
  qpos, _ = _take()
  rec = videos.side_by_side_video(str(tmp_path / "v.mp4"), qpos, qpos,
                                  size=32, max_frames=3)
  assert rec.backend == "skeleton" and rec.frames == 3
  err = capsys.readouterr().err.strip().splitlines()
  assert err == ["egokin: no headless GL backend (no EGL here); writing "
                 "matplotlib skeleton videos instead"]
  with pytest.raises(render.RenderBackendError):
    videos.side_by_side_video(str(tmp_path / "w.mp4"), qpos, size=32,
                              backend="mujoco")
