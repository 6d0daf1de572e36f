"""PoseReg: root integration and camera anchoring against hand-computed
values, loss terms by hand, a tiny training whose loss falls (through the
CLI, on a dataset directory written without rendering), exact resume, and
whole-take prediction.

`write_feature_dataset` (also used by test_egopose.py) writes a dataset
directory in the `egokin.dataset` layout whose features are a fixed random
function of the ground-truth pose, so a small network can learn them."""

import argparse
import dataclasses
import json
import os
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egokin import config_json, dataset, kinematics
from egokin import rotations as rot
from egokin.model import smpl_constants as C
from egokin.motion import authors, library, synth
from egokin.policies import posereg as P
from egokin.train import posereg as T

TINY = T.PoseRegConfig(lstm_size=16, mlp_sizes=(32,), window=16,
                       batch_size=4, steps=60, learning_rate=3e-3,
                       log_every=20, checkpoint_every=40,
                       weight_body_positions=0.0)  # fast to compile


def synthetic_features(qpos: np.ndarray, dim: int = 512) -> np.ndarray:
  """(T, dim) features: tanh of a fixed random projection of the targets."""
  y = np.asarray(T._targets(qpos), np.float64)  # pylint: disable=protected-access
  a = np.random.default_rng(0).standard_normal((y.shape[1], dim)) * 0.3
  return np.tanh(y @ a).astype(np.float32)


DECODE = jax.jit(P.decode)
FRAMES = 45  # one length for all takes: eager jnp ops compile once


def tiny_clips(kinds=(("walk", 1), ("crouch", 2), ("walk", 3))):
  clips = [synth.synthesize(k, s, 1.5, 1.6, name=f"{k}-{i:02d}")
           for i, (k, s) in enumerate(kinds)]
  return [c.slice(0, FRAMES) for c in clips]


def write_feature_dataset(root: str, clips, split) -> str:
  """A dataset directory (manifest, pickle, meta, features.pkl), no video."""
  lib = library.from_clips(clips, split=tuple(split))
  os.makedirs(root, exist_ok=True)
  takes, records = {}, []
  for i, name in enumerate(lib.names):
    d = dataset.make_take(lib.clip(i), int(lib.action_id[i]),
                          int(lib.obj_class[i]), dataset.DatasetConfig(), i)
    d["of_features"] = synthetic_features(d["qpos"])
    takes[name] = d
    records.append({"name": name, "split": split[i],
                    "frames": int(d["qpos"].shape[0])})
  authors.write_authors_dataset(
      os.path.join(root, dataset.DATASET_PICKLE), takes,
      os.path.join(root, dataset.META_FILE),
      [n for n, s in zip(lib.names, split) if s == "train"],
      [n for n, s in zip(lib.names, split) if s == "test"],
      features_path=os.path.join(root, dataset.FEATURES_PICKLE))
  dataset.write_manifest(root, {
      "version": dataset.MANIFEST_VERSION, "motions": None, "settings": {},
      "dataset": dataset.DATASET_PICKLE, "meta": dataset.META_FILE,
      "features": dataset.FEATURES_PICKLE, "takes": records})
  return root


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
  root = str(tmp_path_factory.mktemp("posereg") / "data")
  return write_feature_dataset(root, tiny_clips(), ("train", "train", "test"))


# ----------------------------------------------------------------------------
# Pure functions.


def test_integrate_root_hand_computed():
  vel = jnp.array([[1.0, 0.0, 0.0, np.pi / 2],  # forward 1 m, turn left 90
                   [1.0, 0.0, 0.0, 0.0],  # forward (now world +y)
                   [0.0, 2.0, 0.0, 0.0],  # 2 m to the heading frame's +y
                   [9.0, 9.0, 9.0, 9.0]])  # moves past the last frame
  xy, heading = P.integrate_root(vel, jnp.array([1.0, 2.0]), 0.0, dt=1.0)
  np.testing.assert_allclose(xy, [[1, 2], [2, 2], [2, 3], [0, 3]], atol=1e-6)
  np.testing.assert_allclose(heading, [0, np.pi / 2, np.pi / 2, np.pi / 2],
                             atol=1e-6)


def test_root_velocities_hand_computed():
  q = np.tile(kinematics.rest_qpos(), (3, 1))
  yaw = lambda a: [np.cos(a / 2), 0, 0, np.sin(a / 2)]  # noqa: E731
  q[1, :2] = [0.0, -0.1]  # forward is -y at heading 0: 0.1 m ahead
  q[1, 3:7] = yaw(0.3)
  q[2, :2] = q[1, :2] + 0.05 * np.array([np.sin(0.3), -np.cos(0.3)])
  q[2, 3:7] = yaw(0.3)
  v = np.asarray(P.root_velocities(q, dt=0.1))
  # Heading frame: x = left, y = back (the body faces -y at identity).
  np.testing.assert_allclose(v[0], [0.0, -1.0, 0.0, 3.0], atol=1e-5)
  np.testing.assert_allclose(v[1], [0.0, -0.5, 0.0, 0.0], atol=1e-5)
  np.testing.assert_allclose(v[2], v[1])


def test_targets_decode_round_trip():
  clip = synth.synthesize("walk", 5, 2.0, 2.5)
  out = T._targets(clip.qpos)  # pylint: disable=protected-access
  q = np.asarray(DECODE(out, jnp.asarray(clip.head_pose[0])))
  np.testing.assert_allclose(q[:, :3], clip.qpos[:, :3], atol=2e-4)
  ang = rot.quat_diff_angle(jnp.asarray(q[:, 3:7]), clip.qpos[:, 3:7])
  assert float(jnp.max(ang)) < 1e-3
  np.testing.assert_allclose(q[:, 7:], clip.qpos[:, 7:], atol=1e-5)


def test_anchor_puts_the_head_on_the_camera():
  local = P.local_qpos(P.pose_targets(kinematics.rest_qpos()[None]))[0]
  head_local = np.asarray(kinematics.head_pose(local))
  cam = np.array([3.0, -1.0, 1.6, np.cos(0.6), 0.0, 0.0, np.sin(0.6)])
  anchor = jax.jit(P.anchor_from_camera)
  xy, heading = anchor(jnp.asarray(cam, jnp.float32), local)
  # The rest head looks straight ahead: the root takes the camera's yaw 1.2.
  assert abs(float(heading) - 1.2) < 1e-5
  c, s = np.cos(1.2), np.sin(1.2)
  expect = cam[:2] - np.array([c * head_local[0] - s * head_local[1],
                               s * head_local[0] + c * head_local[1]])
  np.testing.assert_allclose(xy, expect, atol=1e-5)
  xy0, h0 = anchor(jnp.zeros(7), local)  # no camera
  assert float(h0) == 0.0 and np.all(np.asarray(xy0) == 0.0)


def test_loss_terms_hand_computed():
  target = np.array(P.pose_targets(np.tile(kinematics.rest_qpos(), (2, 1))))
  pred = target.copy()
  pred[0, P.HEIGHT] += 0.1  # every body 0.1 m higher
  pred[0, 76] += 0.5  # lateral velocity
  pred[0, 79] += 1.0  # yaw rate
  hand = 7 + 3 * (C.MJ_NAMES.index("L_Hand") - 1)  # a leaf: moves no body
  target[0, hand], pred[0, hand] = -np.pi + 0.1, np.pi - 0.1  # wraps
  pred[1] += 5.0  # masked-out frame
  weights = dict(zip(T.LOSS_TERMS, (2.0, 3.0, 5.0, 7.0, 11.0)))
  loss = jax.jit(lambda p, t, m: T.compute_loss(p, t, m, weights))
  total, terms = loss(pred, target, jnp.array([1.0, 0.0]))
  _, hand_only = loss(target.copy() + (np.arange(80) == hand) * (
      2 * np.pi - 0.2), target, jnp.array([1.0, 0.0]))
  assert float(hand_only["body_positions"]) < 1e-10
  expect = {"root_orientation": 0.0, "root_height": 0.01,
            "joint_angles": 0.04, "root_velocity": 1.25,
            "body_positions": 24 * 0.01}
  for k, v in expect.items():
    assert float(terms[k]) == pytest.approx(v, abs=1e-5), k
  assert float(total) == pytest.approx(
      sum(weights[k] * v for k, v in expect.items()), rel=1e-5)


def test_config_overrides_and_errors(tmp_path):
  c = config_json.replace_from_strings(TINY, ["mlp_sizes=8,8",
                                              "input_noise=0.1"])
  assert c.mlp_sizes == (8, 8) and c.input_noise == 0.1
  with pytest.raises(ValueError, match="window must be positive"):
    T.PoseRegConfig(window=0)
  path = tmp_path / "c.json"
  path.write_text(json.dumps({"steps": 3, "windw": 4}))
  with pytest.raises(ValueError, match=r"c.json: unknown PoseRegConfig .*windw"):
    T.load_config(str(path))


# ----------------------------------------------------------------------------
# Training (one CLI run, one interrupted + resumed run).


def _train_parser():
  from egokin.commands import train as train_cmd
  parser = argparse.ArgumentParser()
  train_cmd.register(parser.add_subparsers(dest="command"))
  return parser


@pytest.fixture(scope="module")
def cli_run(data_dir, tmp_path_factory):
  out = str(tmp_path_factory.mktemp("posereg_run") / "run")
  sets = [f"{k}={v}" for k, v in TINY.to_dict().items() if k != "mlp_sizes"]
  argv = ["train", "posereg", "--data", data_dir, "--out", out,
          "--set", "mlp_sizes=32"] + sum((["--set", s] for s in sets), [])
  args = _train_parser().parse_args(argv)
  assert args.func(args) == 0
  return out


def test_cli_training_loss_falls(cli_run):
  rows = [json.loads(line) for line in
          open(os.path.join(cli_run, T.METRICS_FILE), encoding="utf-8")]
  losses = [r["train/loss"] for r in rows if "train/loss" in r]
  assert len(losses) == 3
  assert losses[-1] < 0.6 * losses[0]
  ev = json.load(open(os.path.join(cli_run, T.EVAL_FILE), encoding="utf-8"))
  assert ev["step"] == 60 and ev["takes"] == ["walk-02"]
  assert np.isfinite(ev["mpjpe"]) and ev["mpjpe"] > 0
  assert [r["step"] for r in rows if "eval/mpjpe" in r] == [40, 60]
  assert T.load_config(os.path.join(cli_run, T.CONFIG_FILE)) == TINY


def test_resume_equals_uninterrupted(cli_run, data_dir, tmp_path):
  half = str(tmp_path / "half")
  # SIGINT after the first chunk: a checkpoint at step 20, then a clean stop.
  ev = T.train(TINY, data_dir, half, progress=False,
               log_fn=lambda step, _: os.kill(os.getpid(), signal.SIGINT))
  assert ev["step"] == 20 and T.features_train.latest_step(half) == 20
  with pytest.raises(ValueError, match="--resume"):
    T.train(TINY, data_dir, half, progress=False)
  ev = T.train(TINY, data_dir, half, resume=half, progress=False)
  assert ev["step"] == 60
  a, b = T.restore_checkpoint(cli_run), T.restore_checkpoint(half)
  jax.tree.map(np.testing.assert_array_equal, a["params"], b["params"])
  np.testing.assert_array_equal(a["stats"].target_std, b["stats"].target_std)


def test_predict_whole_take(cli_run, data_dir):
  params, config = T.load_posereg(cli_run)
  ds, _ = dataset.load_dataset(data_dir)
  take = ds.takes["walk-02"]
  inputs = {"features": take["of_features"], "cam_pose": take["cam_pose"]}
  q = T.predict_posereg(params, config, inputs)
  n = take["qpos"].shape[0]
  assert q.shape == (n, 76) and np.all(np.isfinite(q))
  np.testing.assert_allclose(np.linalg.norm(q[:, 3:7], axis=1), 1.0,
                             atol=1e-5)
  # Padding to the bucket length changes nothing: the unpadded network.
  stats = P.Stats(**params["stats"])
  x = P.standardize(jnp.asarray(take["of_features"]), stats.feature_mean,
                    stats.feature_std)
  out = jax.jit(T.make_model(config).apply)({"params": params["net"]},
                                            x[None])[0]
  out = out * stats.target_std + stats.target_mean
  ref = DECODE(out, jnp.asarray(take["cam_pose"][0], jnp.float32))
  np.testing.assert_allclose(q, ref, atol=2e-4)
  ctx = T.posereg_context(params, config, take["of_features"])
  assert ctx.shape == (n, 2 * config.lstm_size)
  with pytest.raises(ValueError, match=r"'features'\]: expected shape"):
    T.predict_posereg(params, config, {"features": np.zeros((5, 3)),
                                       "cam_pose": np.zeros((5, 7))})
  preds = T.predict_dataset(cli_run, data_dir, "test")
  np.testing.assert_allclose(preds["walk-02"], q, atol=1e-6)


def test_takes_without_features_are_refused(data_dir, tmp_path):
  ds, _ = dataset.load_dataset(data_dir)
  bare = authors.AuthorsDataset(
      {n: {k: v for k, v in t.items() if k != "of_features"}
       for n, t in ds.takes.items()}, ds.train, ds.test)
  with pytest.raises(ValueError, match="has no 'of_features'"):
    T.takes_from_dataset(bare, bare.train, "DIR")


def test_chunk_ends():
  c = dataclasses.replace(TINY, steps=50, log_every=20, checkpoint_every=30)
  assert T.chunk_ends(0, c) == [20, 30, 50]
  assert T.chunk_ends(30, c) == [50]
  assert T.chunk_ends(50, c) == []


def test_report_method(cli_run, data_dir):
  from egokin.report import methods
  ds, _ = dataset.load_dataset(data_dir)
  take = ds.takes["walk-02"]
  method = methods.make_method("posereg", checkpoint=cli_run)
  assert not method.simulated and method.checkpoints == (cli_run,)
  inputs = methods.TakeInputs("walk-02", take, take["of_features"])
  out = methods.check_prediction("posereg", inputs, method.predict(inputs))
  params, config = T.load_posereg(cli_run)
  np.testing.assert_allclose(out["qpos"], T.predict_posereg(params, config, {
      "features": take["of_features"], "cam_pose": take["cam_pose"]}),
                             atol=1e-6)
  assert out["resets"] == 0 and out["fell"] is None
  with pytest.raises(methods.MethodUnavailable, match="no posereg run"):
    methods.make_method("posereg", checkpoint=str(data_dir) + "/nope")


def test_export_predicts_as_the_run(cli_run, data_dir, tmp_path):
  """`egokin export posereg`: the weights without the optimiser state give
  the run's predictions exactly; a damaged export names the file and key."""
  from egokin import cli
  out = str(tmp_path / "posereg_asset")
  assert cli.main(["export", "posereg", "--run", cli_run, "--out", out]) == 0
  meta = json.load(open(os.path.join(out, T.EXPORT_META), encoding="utf-8"))
  assert meta["step"] == 60 and meta["eval"]["step"] == 60
  run_size = sum(os.path.getsize(os.path.join(d, f))
                 for d, _, fs in os.walk(os.path.join(cli_run, "checkpoints"))
                 for f in fs)
  assert os.path.getsize(os.path.join(out, T.EXPORT_FILE)) < run_size
  ds, _ = dataset.load_dataset(data_dir)
  take = ds.takes["walk-02"]
  inputs = {"features": take["of_features"], "cam_pose": take["cam_pose"]}
  (p_run, c_run), (p_exp, c_exp) = T.load_posereg(cli_run), T.load_posereg(out)
  assert c_exp == c_run
  np.testing.assert_array_equal(T.predict_posereg(p_exp, c_exp, inputs),
                                T.predict_posereg(p_run, c_run, inputs))
  with pytest.raises(ValueError, match="exported PoseReg run"):
    T.load_posereg(out, step=20)
  npz = os.path.join(out, T.EXPORT_FILE)
  with np.load(npz) as z:
    arrays = {k: z[k] for k in z.files}
  name = next(k for k in arrays if k.startswith("net/"))
  arrays[name] = arrays[name][..., :1]
  np.savez(npz, **arrays)
  with pytest.raises(ValueError, match=f"posereg.npz: key '{name}' has shape"):
    T.load_posereg(out)


def test_evaluate_is_per_take(cli_run, data_dir):
  """The held-out loss terms are per take: a take and its copy 2 m away
  score as the take alone (the root-velocity targets are finite
  differences, which must not run across the seam between two takes)."""
  params, config = T.load_posereg(cli_run)
  ds, _ = dataset.load_dataset(data_dir)
  (take,) = T.takes_from_dataset(ds, ["walk-02"], data_dir)
  shift = np.zeros(76, np.float32)
  shift[0] = 2.0
  moved = take._replace(name="moved", qpos=take.qpos + shift,
                        cam_pose=take.cam_pose + shift[:7])
  one = T.evaluate(params, config, [take])
  two = T.evaluate(params, config, [take, moved])
  assert two["frames"] == 2 * one["frames"]
  # (E_root and E_cam, the authors' I - T_pred T_gt^-1, are not invariant
  # to moving both poses; the losses and the MPJPEs are.)
  keys = [k for k in one if k.startswith("loss") or "mpjpe" in k]
  assert "loss/root_velocity" in keys and "global_mpjpe" in keys
  for key in keys:
    assert two[key] == pytest.approx(one[key], rel=1e-4, abs=1e-6), key
