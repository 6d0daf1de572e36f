"""Supervised training of the kinematic policy: Eq. 2 and the init loss on
hand-computed cases, schedules, windows, bad-input errors, a tiny run whose
loss falls, exact resume after SIGINT, load_kinpoly, the CLI. Every run uses
experiments/kinpoly_sl_cpu.json, so they share one compiled update (~45 s
to compile on a 2-core CPU: those tests are marked slow)."""

import dataclasses
import json
import os
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as R

from egokin import cli, config_json
from egokin import io as eio
from egokin.kinematics import rest_qpos
from egokin.model import smpl_constants as C
from egokin.motion import authors, synthesize_library
from egokin.train import kinpoly_data as kd
from egokin.train import kinpoly_sl as sl

CPU_CONFIG = os.path.join(os.path.dirname(__file__), "..", "experiments",
                          "kinpoly_sl_cpu.json")
GPU_CONFIG = CPU_CONFIG.replace("_cpu", "_gpu")


def _tiny_takes(seed=0):
  """4 synthesized takes in the authors' layout, random 512-D features."""
  lib = synthesize_library(n=4, seed=seed, min_seconds=1.0, max_seconds=1.5)
  rng = np.random.default_rng(seed)
  takes = {}
  for i in range(lib.num_clips):
    c = lib.clip(i)
    n = c["qpos"].shape[0]
    cid, act = int(lib.obj_class[i]), int(lib.action_id[i])
    obj = np.asarray(c["obj_pose"], np.float64) if cid >= 0 else np.zeros(
        (n, 7))
    one_hot = np.zeros((n, 4))
    if act < 4:
      one_hot[:, act] = 1.0
    cam = np.asarray(c["head_pose"], np.float64).copy()
    cam[:, :3] += rng.normal(scale=0.01, size=(n, 3))
    takes[f"take-{i}"] = {
        "qpos": np.asarray(c["qpos"], np.float64),
        "qvel": np.asarray(c["qvel"], np.float64),
        "head_pose": np.asarray(c["head_pose"], np.float64),
        "head_vels": np.zeros((n, 6)), "cam_pose": cam,
        "obj_pose": obj, "obj_pose_gt": obj,
        "obj_head_relative_poses": np.zeros((n, 7)), "obj_class": cid,
        "action_one_hot": one_hot,
        "wbpos": np.asarray(c["body_pos"], np.float64).reshape(n, 72),
        "of_features": rng.normal(size=(n, 512)).astype(np.float32)}
  return takes


@pytest.fixture(scope="module")
def takes():
  return _tiny_takes()


@pytest.fixture(scope="module")
def dataset(takes):
  return authors.AuthorsDataset(takes=takes)


@pytest.fixture(scope="module")
def cfg():
  return config_json.load_json(sl.KinSLConfig, CPU_CONFIG)


@pytest.fixture(scope="module")
def trained(dataset, cfg, tmp_path_factory):
  out = str(tmp_path_factory.mktemp("kinpoly_run"))
  state, history = sl.train_sl(dataset, cfg, out, progress_fn=lambda s, m: 0)
  return out, state, history


# ----------------------------------------------------------------------------
# Losses.


def _gt_case():
  """3 frames standing still at (0, 0, 0.9); a box at (1, 0.5, 0.5)."""
  q = np.tile(rest_qpos((0.0, 0.0, 0.9)), (3, 1))
  obj = np.tile(np.array([1.0, 0.5, 0.5, 1, 0, 0, 0], np.float32), (3, 1))
  return {"qpos": q, "obj_pose": obj, "obj_class": np.ones(3, np.int32),
          "mask": np.ones(3, bool)}


def _rest_bodies(root):
  """Body positions (24, 3) of the rest pose: offsets summed along the tree."""
  pos = np.zeros((24, 3))
  pos[0] = root
  for i in range(1, 24):
    pos[i] = pos[C.MJ_PARENTS[i]] + C.MJ_OFFSETS[i]
  return pos


_sl_loss = jax.jit(sl.compute_sl_loss)


def test_sl_loss_by_hand():
  gt = _gt_case()
  theta = 0.3
  pred_q = gt["qpos"].copy()
  pred_q[1, 0] += 0.1  # frame 1: root 10 cm along +x
  pred_q[2, 3:7] = R.from_euler("z", theta).as_quat()[[3, 0, 1, 2]]
  action = np.zeros((2, 82), np.float32)
  action[0, :6] = [1, 0, 0, 0, 0, 2]  # the truth stands still: error 5
  loss, t = _sl_loss({"qpos": pred_q, "action": action}, gt,
                     sl.KinSLConfig().weights())
  body = _rest_bodies(gt["qpos"][0, :3])
  turned = R.from_euler("z", theta).apply(body - body[0]) + body[0]
  rot6d = 4 * (1 - np.cos(theta))  # |6d(Rz) - 6d(I)|^2
  d = gt["obj_pose"][0, :3] - gt["qpos"][0, :3]
  want = {"root_pos": 0.01 / 3, "root_rot": rot6d / 3, "joint": 0.0,
          "body_pos": (24 * 0.01 + np.sum((turned - body) ** 2)) / 3,
          "root_vel": 5.0 / 2,
          "obj_pos": (0.01 + np.sum((R.from_euler("z", -theta).apply(d)
                                     - d) ** 2)) / 3,
          "obj_rot": rot6d / 3}
  for k, v in want.items():
    assert float(t[k]) == pytest.approx(v, rel=1e-4, abs=1e-6), k
  w = sl.KinSLConfig().weights()
  assert float(loss) == pytest.approx(sum(w[k] * want[k] for k in want),
                                      rel=1e-4)
  # Frame 2 masked out: means over frames 0, 1 and transition 0 only.
  _, t2 = _sl_loss({"qpos": pred_q, "action": action},
                   dict(gt, mask=np.array([True, True, False])), w)
  assert float(t2["root_pos"]) == pytest.approx(0.01 / 2, rel=1e-4)
  assert float(t2["root_rot"]) == pytest.approx(0.0, abs=1e-6)
  assert float(t2["root_vel"]) == pytest.approx(5.0, rel=1e-5)
  # No object: object terms are zero.
  _, t3 = _sl_loss({"qpos": pred_q, "action": action},
                   dict(gt, obj_class=-np.ones(3, np.int32)), w)
  assert float(t3["obj_pos"]) == 0.0 and float(t3["obj_rot"]) == 0.0


def test_sl_loss_joint_and_velocity_targets():
  gt = _gt_case()
  gt["qpos"][1:, 0] += 0.05  # the truth moves 5 cm along +x at frame 1
  pred_q = gt["qpos"].copy()
  pred_q[:, 7 + 3] += 0.2  # one hinge off by 0.2 rad in every frame
  pred_q[:, 7 + 20] -= 0.1
  action = np.zeros((2, 82), np.float32)
  _, t = _sl_loss({"qpos": pred_q, "action": action}, gt,
                  sl.KinSLConfig().weights())
  assert float(t["joint"]) == pytest.approx(0.04 + 0.01, rel=1e-5)
  # Forward is -y: +x is the agent's left; |v|^2 = (0.05 * 30)^2 at t = 0.
  assert float(t["root_vel"]) == pytest.approx(1.5 ** 2 / 2, rel=1e-4)
  assert float(t["root_pos"]) == 0.0


def test_init_loss_by_hand():
  gt_q = rest_qpos((0.3, -0.2, 0.9))
  gt_v = np.zeros(75, np.float32)
  q = gt_q.copy()
  q[2] += 0.2
  v = gt_v.copy()
  v[[0, 40]] = [0.5, -0.5]
  w = sl.KinSLConfig().weights()
  loss, t = sl.compute_init_loss(q, v, gt_q, gt_v, w)
  assert float(t["root_pos"]) == pytest.approx(0.04, rel=1e-5)
  assert float(t["body_pos"]) == pytest.approx(24 * 0.04, rel=1e-4)
  assert float(t["vel"]) == pytest.approx(0.5, rel=1e-6)
  assert float(loss) == pytest.approx(50 * 0.04 + 10 * 0.96 + 0.1 * 0.5,
                                      rel=1e-4)


def test_body_positions_match_forward_kinematics(takes):
  # wbpos: the synthesizer's kinematics.forward_kinematics of the take.
  t = takes["take-1"]
  np.testing.assert_allclose(
      np.asarray(sl.body_positions(jnp.asarray(t["qpos"], jnp.float32))),
      t["wbpos"].reshape(-1, 24, 3), atol=1e-5)


def test_schedules():
  cfg = sl.KinSLConfig(steps=100)
  assert sl.teacher_prob(cfg, 0) == pytest.approx(0.3)
  assert sl.teacher_prob(cfg, 50) == pytest.approx(0.15)
  assert sl.teacher_prob(cfg, 200) == pytest.approx(0.0)
  assert [sl.window_length(cfg, s) for s in (0, 14, 15, 50, 99, 100)] == \
      [80, 80, 90, 110, 140, 150]
  short = dataclasses.replace(cfg, length_steps=10, teacher_steps=10)
  assert sl.window_length(short, 10) == 150
  assert sl.teacher_prob(short, 5) == pytest.approx(0.15)


def test_configs_json_and_overrides():
  gpu = config_json.load_json(sl.KinSLConfig, GPU_CONFIG)
  assert gpu.batch_size == 256 and gpu.learning_rate == 5e-4
  assert gpu.policy.step_gru == 1024 and gpu.policy.step_mlp == (1024, 512,
                                                                   256)
  assert (gpu.length_start, gpu.length_end) == (80, 150)
  assert sl.KinSLConfig.from_dict(json.loads(json.dumps(gpu.to_dict()))) == \
      gpu
  c = sl.load_config(CPU_CONFIG, ["policy.use_camera=false", "steps=7"])
  assert not c.policy.use_camera and c.steps == 7
  with pytest.raises(ValueError, match="unknown KinSLConfig key"):
    sl.load_config(CPU_CONFIG, ["stepz=3"])
  with pytest.raises(ValueError, match="section"):
    sl.load_config(None, ["policy=3"])


# ----------------------------------------------------------------------------
# Data.


def test_windows(dataset):
  data = kd.load_kin_data(dataset)
  assert data.names == tuple(dataset.takes)
  lengths = [dataset.takes[n]["qpos"].shape[0] for n in data.names]
  np.testing.assert_array_equal(data.length, lengths)
  jdata = jax.tree.map(jnp.asarray, data)
  w = jax.jit(kd.sample_windows, static_argnums=(2, 3))(
      jax.random.PRNGKey(0), jdata, 16, 40)
  assert w.qpos.shape == (16, 40, 76) and w.mask.shape == (16, 40)
  assert w.inputs["features"].shape == (16, 40, 512)
  qpos = np.asarray(data.qpos)
  for b in range(16):
    row = int(np.flatnonzero((qpos == np.asarray(w.qpos[b, 0])).all(1))[0])
    k = int(np.searchsorted(data.start, row, "right") - 1)
    n = min(40, data.start[k] + data.length[k] - row)
    assert int(np.asarray(w.mask[b]).sum()) == n
    np.testing.assert_array_equal(np.asarray(w.qpos[b, :n]),
                                  qpos[row:row + n])
    # Padding repeats the take's last frame; the previous camera is frame
    # t-1 of the same take (frame 0 itself at its start).
    np.testing.assert_array_equal(np.asarray(w.qpos[b, n:]),
                                  np.broadcast_to(qpos[row + n - 1],
                                                  (40 - n, 76)))
    prev = max(row - 1, int(data.start[k]))
    np.testing.assert_array_equal(np.asarray(w.inputs["cam_pose_prev"][b, 0]),
                                  np.asarray(data.cam_pose)[prev])
  whole = kd.whole_takes(jdata)
  np.testing.assert_array_equal(np.asarray(whole.mask).sum(1), lengths)


def _write(takes, path):
  authors.write_authors_dataset(path, takes)


def _write_unchecked(takes, path):
  eio.atomic_pickle_dump(path, takes, protocol=4)


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.pop("cam_pose"), r"take 'take-1'.*missing key 'cam_pose'"),
    (lambda t: t.update(obj_pose=t["obj_pose"][:, :5]),
     r"take 'take-1': key 'obj_pose': expected shape \(T, 7\*K\)"),
    (lambda t: t.update(cam_pose=t["cam_pose"][:-1]),
     r"take 'take-1': key 'cam_pose': expected shape \(T, 7\) with T="),
    (lambda t: t.pop("of_features"),
     r"take 'take-1'.*missing key 'of_features'"),
    (lambda t: t.update(obj_class=7),
     r"take 'take-1': key 'obj_class': expected -1 .. 3"),
])
def test_bad_input_errors(takes, tmp_path, edit, match):
  bad = {k: dict(v) for k, v in takes.items()}
  edit(bad["take-1"])
  path = str(tmp_path / "data.pkl")
  _write_unchecked(bad, path)
  with pytest.raises(eio.FileFormatError, match=match) as e:
    kd.load_kin_data(path)
  assert path in str(e.value)


def test_short_take_and_feature_width_errors(takes):
  bad = {k: dict(v) for k, v in takes.items()}
  bad["take-0"] = {k: (v[:1] if isinstance(v, np.ndarray) else v)
                   for k, v in bad["take-0"].items()}
  ds = authors.AuthorsDataset(takes=bad)
  with pytest.raises(eio.FileFormatError, match=r"take-0.*T >= 2"):
    kd.load_kin_data(ds)
  with pytest.raises(eio.FileFormatError,
                     match=r"take 'take-0': key 'of_features': expected "
                     r"shape \(T, 64\)"):
    kd.load_kin_data(authors.AuthorsDataset(takes=takes), feature_dim=64)
  # Without features the windows have none.
  data = kd.load_kin_data(authors.AuthorsDataset(takes=takes),
                          feature_dim=None)
  assert data.features.shape == (data.num_frames, 0)


# ----------------------------------------------------------------------------
# Training.


@pytest.mark.slow  # the update compiles once for these (~45 s)
def test_tiny_run_loss_falls(trained, cfg):
  out, state, history = trained
  assert int(state.iteration) == cfg.steps
  assert [s for s, _ in history] == list(range(20, cfg.steps + 1, 20))
  first, last = history[0][1], history[-1][1]
  for k in ("sl/root_pos", "sl/root_rot", "sl/joint", "sl/root_vel",
            "sl/body_pos", "sl/obj_pos", "sl/obj_rot", "init/vel",
            "schedule/teacher_prob", "schedule/length"):
    assert k in last and np.isfinite(last[k]), k
  assert last["sl/loss"] < 0.75 * first["sl/loss"], (first, last)
  assert last["init/loss"] < first["init/loss"]
  assert sorted(os.listdir(out)) == ["ckpt_100", "ckpt_50", "config.json"]


@pytest.mark.slow
def test_load_kinpoly(trained, cfg):
  out, state, _ = trained
  policy, params, loaded = sl.load_kinpoly(out)
  assert loaded == cfg
  jax.tree.map(np.testing.assert_array_equal, params,
               jax.device_get(state.params))
  # The input statistics were fitted (not the initial 0 / 1).
  assert float(jnp.abs(params["step"]["mean"]).sum()) > 0
  assert policy.input_size == params["step"]["mean"].shape[0]


@pytest.mark.slow
def test_export_kinpoly_round_trip_and_errors(trained, cfg, tmp_path):
  """`egokin export kinpoly`: the weights alone, read back bit-identically
  by load_kinpoly; a damaged export names the file, key and shape."""
  run, state, _ = trained
  out = str(tmp_path / "asset")
  assert cli.main(["export", "kinpoly", "--run", run, "--out", out]) == 0
  assert sorted(os.listdir(out)) == ["config.json", "export.json",
                                     "kinpoly.npz"]
  with open(os.path.join(out, "export.json")) as f:
    meta = json.load(f)
  assert meta["stage"] == "sl" and meta["step"] == cfg.steps
  _, params, loaded = sl.load_kinpoly(out)
  assert loaded == cfg
  want = jax.device_get(state.params)
  jax.tree.map(np.testing.assert_array_equal, params, want)
  run_bytes = sum(os.path.getsize(os.path.join(d, f))
                  for d, _, fs in os.walk(os.path.join(run, f"ckpt_{cfg.steps}"))
                  for f in fs)
  assert os.path.getsize(os.path.join(out, "kinpoly.npz")) < run_bytes / 2
  # estimate.load_models reads the export, its stage from export.json.
  from egokin import estimate
  from egokin.policies import uhc as uhc_lib
  from egokin.policies.networks import MLP
  from egokin.train.normalize import init_normalizer
  u = uhc_lib.UHC(params=MLP((8,), 75, "tanh").init(jax.random.PRNGKey(0),
                                                    jnp.zeros((1, 661))),
                  normaliser=init_normalizer(661), hidden_sizes=(8,),
                  activation="tanh", obs_clip=5.0, normalize_observations=True,
                  residual_force_scale=100.0, residual_force_limit=100.0)
  uhc_lib.save_uhc(str(tmp_path / "uhc"), u)
  models = estimate.load_models(out, str(tmp_path / "uhc"))
  assert models.source["stage"] == "sl"
  assert models.source["uhc"] == os.path.abspath(tmp_path / "uhc")
  # A controller passed in is used as is; `uhc` only names it.
  again = estimate.load_models(out, str(tmp_path / "uhc"), controller=u)
  assert again.uhc is u and again.source == models.source
  jax.tree.map(np.testing.assert_array_equal, models.params, want)
  with np.load(os.path.join(out, "kinpoly.npz")) as z:
    arrays = {k: z[k] for k in z.files}
  name = sorted(arrays)[0]
  bad = dict(arrays, **{name: arrays[name][..., :1]})
  np.savez(os.path.join(out, "kinpoly.npz"), **bad)
  with pytest.raises(ValueError, match=f"kinpoly.npz: key '{name}' has shape"):
    sl.load_kinpoly(out)
  del bad[name]
  np.savez(os.path.join(out, "kinpoly.npz"), **bad)
  with pytest.raises(ValueError, match=f"missing key '{name}'"):
    sl.load_kinpoly(out)


@pytest.mark.slow
def test_resume_after_sigint_equals_uninterrupted(dataset, cfg, tmp_path):
  cfg = dataclasses.replace(cfg, steps=6, log_every=2, checkpoint_every=100)
  whole, _ = sl.train_sl(dataset, cfg, str(tmp_path / "a"),
                         progress_fn=lambda s, m: 0)

  def interrupt(step, metrics):
    if step == 2:
      os.kill(os.getpid(), signal.SIGINT)

  cut = str(tmp_path / "b")
  stopped, hist = sl.train_sl(dataset, cfg, cut, progress_fn=interrupt)
  assert int(stopped.iteration) == 2 and [s for s, _ in hist] == [2]
  assert "ckpt_2" in os.listdir(cut)
  with pytest.raises(FileExistsError, match="already holds checkpoints"):
    sl.train_sl(dataset, cfg, cut, progress_fn=lambda s, m: 0)
  resumed, hist = sl.train_sl(dataset, cfg, cut, resume=True,
                              progress_fn=lambda s, m: 0)
  assert [s for s, _ in hist] == [4, 6]
  jax.tree.map(np.testing.assert_array_equal, jax.device_get(resumed.params),
               jax.device_get(whole.params))
  jax.tree.map(np.testing.assert_array_equal,
               jax.device_get(resumed.opt_state),
               jax.device_get(whole.opt_state))


@pytest.mark.slow
def test_evaluate_rollouts(trained, dataset, cfg):
  _, state, _ = trained
  data = jax.tree.map(jnp.asarray, kd.load_kin_data(dataset))
  ev = sl.make_evaluate(cfg.policy)(state.params, kd.whole_takes(data, 30))
  for k in ("eval/root_pos_m", "eval/mpjpe_mm", "eval/global_mpjpe_mm",
            "eval/init_root_pos_m"):
    assert np.isfinite(float(ev[k])), k
  assert 0 < float(ev["eval/mpjpe_mm"]) < 1000


def test_evaluate_checkpoint_split_errors(dataset, tmp_path):
  # Checked before any checkpoint is read (the path does not exist).
  with pytest.raises(ValueError, match=r"<dataset>: no test split"):
    sl.evaluate_checkpoint(str(tmp_path / "none"), dataset)
  with pytest.raises(ValueError, match="split must be"):
    sl.evaluate_checkpoint(str(tmp_path / "none"), dataset, "val")


@pytest.mark.slow
def test_eval_kinpoly_cli_equals_make_evaluate(trained, takes, cfg,
                                               tmp_path, capsys):
  run, state, _ = trained
  path, out = str(tmp_path / "data.pkl"), str(tmp_path / "eval.json")
  _write(takes, path)
  assert cli.main(["eval", "kinpoly", "--checkpoint", run, "--data", path,
                   "--split", "all", "--length", "30", "--json", out]) == 0
  assert "MPJPE" in capsys.readouterr().out
  got = json.load(open(out))
  data = jax.tree.map(jnp.asarray, kd.load_kin_data(authors.AuthorsDataset(
      takes=takes)))
  want = sl.make_evaluate(cfg.policy)(state.params, kd.whole_takes(data, 30))
  assert got["takes"] == len(takes) and got["length"] == 30
  for k, v in want.items():
    assert got[k] == pytest.approx(float(v), rel=1e-6), k
  assert cli.main(["eval", "kinpoly", "--checkpoint", run, "--data",
                   path]) == 2
  assert "no test split" in capsys.readouterr().err


@pytest.mark.slow
def test_cli(takes, tmp_path, capsys):
  path = str(tmp_path / "data.pkl")
  _write(takes, path)
  out = str(tmp_path / "run")
  rc = cli.main(["train", "kinpoly", "--stage", "sl", "--data", path,
                 "--config", CPU_CONFIG, "--set", "steps=2",
                 "--set", "log_every=1", "--out", out])
  assert rc == 0
  assert "checkpoints in" in capsys.readouterr().out
  rows = [json.loads(r) for r in open(os.path.join(out, "metrics.jsonl"))]
  assert [r["step"] for r in rows] == [1, 2]
  assert config_json.load_json(sl.KinSLConfig, os.path.join(
      out, "config.json")).steps == 2
  with pytest.warns(UserWarning, match=r"changed config: \['steps'\]"):
    rc = cli.main(["train", "kinpoly", "--stage", "sl", "--data", path,
                   "--set", "steps=3", "--out", out, "--resume", out])
  assert rc == 0
  assert [json.loads(r)["step"] for r in open(
      os.path.join(out, "metrics.jsonl"))] == [1, 2, 3]
  # Resumed, a dyna run finds its supervised run and controller in its
  # dyna.json; given ones win.
  from egokin.commands.train_kinpoly import resumed_sources
  run = tmp_path / "resumed"
  run.mkdir()
  (run / "dyna.json").write_text(json.dumps({"sl_run": "/a/sl",
                                             "uhc": "/a/uhc"}))
  assert resumed_sources(str(run), None, None) == ("/a/sl", "/a/uhc")
  assert resumed_sources(str(run), "/b", None) == ("/b", "/a/uhc")
  assert resumed_sources(None, None, None) == (None, None)
  assert resumed_sources(out, None, None) == (None, None)  # an sl run
  # Alg. 2 starts from a supervised run: without --init it says so.
  rc = cli.main(["train", "kinpoly", "--stage", "dyna", "--data", path,
                 "--out", out])
  assert rc == 2 and "needs --init SL_RUN" in capsys.readouterr().err
  # Nor does it train a take without its object (the env would drop it).
  rc = cli.main(["train", "kinpoly", "--stage", "dyna", "--data", path,
                 "--init", out, "--set", "objects=[]", "--out",
                 str(tmp_path / "dyna")])
  assert rc == 2 and "key 'objects' is [], but clips need" in \
      capsys.readouterr().err
  rc = cli.main(["train", "kinpoly", "--data", path, "--out", out,
                 "--set", "bogus=1"])
  assert rc == 2 and "unknown KinSLConfig key" in capsys.readouterr().err


# ----------------------------------------------------------------------------
# Sweeps (egokin.train.sweep_kinpoly): members vmapped on one device.


SWEEP_MEMBERS = [{"seed": 0, "learning_rate": 0.002},
                 {"seed": 3, "learning_rate": 0.0005}]


@pytest.mark.slow
def test_sl_sweep_member_equals_its_run_alone(dataset, cfg, tmp_path):
  """Member 1 of a vmapped 2-member sweep (other seed and rate) computes
  what `train_sl` of its config computes alone: params and per-step loss;
  the held-out metrics are the final params' own."""
  from egokin.train import sweep_kinpoly as sk
  steps = 3
  run_cfg = dataclasses.replace(cfg, steps=steps, log_every=1)
  data, _ = sl.load_train_test(dataset, run_cfg)
  states, metrics = sk.run_sl_sweep(data, run_cfg, SWEEP_MEMBERS,
                                    held_out=data)
  assert metrics["loss"].shape == (2, steps)
  alone_cfg = sk.member_config(run_cfg, SWEEP_MEMBERS[1])
  assert (alone_cfg.seed, alone_cfg.learning_rate) == (3, 0.0005)
  alone, history = sl.train_sl(dataset, alone_cfg, str(tmp_path / "alone"),
                               progress_fn=lambda s, m: None)
  member = jax.tree.map(lambda x: x[1], states.params)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=2e-4,
                                                       atol=2e-6),
               member, alone.params)
  np.testing.assert_allclose(metrics["loss"][1],
                             [m["loss"] for _, m in history], rtol=1e-4)
  # Member 0 (seed 0) is another run: its weights differ (the input
  # statistics, fitted on the same data, do not).
  other = jax.tree.map(lambda x: x[0], states.params)
  assert any(not np.allclose(a, b) for a, b in zip(
      jax.tree.leaves(other), jax.tree.leaves(member)))
  windows = kd.whole_takes(jax.tree.map(jnp.asarray, data),
                           run_cfg.eval_length)
  want = sl.make_evaluate(run_cfg.policy)(alone.params, windows)
  assert metrics["eval/mpjpe_mm"].shape == (2,)
  np.testing.assert_allclose(metrics["eval/mpjpe_mm"][1],
                             float(want["eval/mpjpe_mm"]), rtol=1e-3)
  rows = sk.summarize_sl(SWEEP_MEMBERS, metrics)
  np.testing.assert_allclose(rows[1]["final_loss"], metrics["loss"][1, -1],
                             rtol=1e-6)  # the last fifth of 3 steps: 1


def test_sl_sweep_cli_and_bad_names(takes, tmp_path, capsys):
  from egokin.train import sweep_kinpoly as sk
  path = str(tmp_path / "data.pkl")
  _write(takes, path)
  grid = tmp_path / "grid.json"
  grid.write_text(json.dumps({"learning_rate": [0.002, 0.0005],
                              "seed": [3]}))  # 2 members, as above
  out = tmp_path / "sweep"
  assert cli.main(["sweep", CPU_CONFIG, "--grid", str(grid), "--env",
                   "kinpoly-sl", "--dataset", path, "--iterations", "2",
                   "--out", str(out)]) == 0
  assert "member 1: learning_rate=0.0005, seed=3" in capsys.readouterr().out
  rows = json.loads((out / "results.json").read_text())
  assert [(r["learning_rate"], r["seed"]) for r in rows] == [
      (0.002, 3), (0.0005, 3)]
  assert all(np.isfinite(r["final_loss"]) for r in rows)
  lines = [json.loads(r) for r in
           (out / "metrics.jsonl").read_text().splitlines()]
  assert [(r["member"], r["iteration"]) for r in lines] == [
      (0, 1), (0, 2), (1, 1), (1, 2)]
  # Same seed: the first loss (before any update) is the same at both rates.
  assert lines[0]["loss"] == pytest.approx(lines[2]["loss"], rel=1e-5)
  assert "| member | learning_rate | seed | final_loss |" in (
      out / "results.md").read_text()
  with pytest.raises(ValueError, match="batch_size: not sweepable"):
    sk.run_sl_sweep(None, sl.KinSLConfig(), [{"batch_size": 8}])
  assert cli.main(["sweep", CPU_CONFIG, "--grid", str(grid), "--env",
                   "kinpoly-sl"]) == 2
  assert "needs --dataset" in capsys.readouterr().err


def test_export_lineage_names_the_chain(tmp_path):
  """A dyna run's export.json names its --init, its UHC and, where the init
  was itself an export, that export's own record (a continued run's chain);
  an sl run has none."""
  first = tmp_path / "first_export"
  first.mkdir()
  first_meta = {"format": 1, "stage": "dyna", "run": "/runs/cpu", "step": 450}
  eio.atomic_write_json(str(first / "export.json"), first_meta)
  run = tmp_path / "continued"
  run.mkdir()
  eio.atomic_write_json(str(run / "dyna.json"),
                    {"sl_run": str(first), "uhc": "/assets/uhc_new",
                     "takes": ["walk-0001"]})
  got = sl._lineage(str(run))
  assert got == {"init": str(first), "uhc": "/assets/uhc_new",
                 "init_export": first_meta}
  sl_run = tmp_path / "sl"
  sl_run.mkdir()
  assert sl._lineage(str(sl_run)) == {}
