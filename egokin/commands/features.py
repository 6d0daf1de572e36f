"""`egokin train features` and `egokin features`: the flow-feature CNN.

    egokin train features --data DIR [--config FILE] [--set key=value ...]
                          [--resume RUN] --out RUN
    egokin features VIDEO [--camera traj.csv] [--checkpoint RUN]
                    [--flow-cache DIR] --out take.npz
    egokin features VIDEO|FOLDER ... [--camera CSV_FOLDER] --out FOLDER
    egokin features --dataset DIR [--checkpoint RUN]

`train features` trains the CNN (`egokin.features.train`) on a dataset of
`egokin synth dataset`, writing RUN/config.json, RUN/checkpoints/<step>/,
RUN/tb/ (TensorBoard) and RUN/eval.json (held-out head-velocity RMSE of the
CNN and of the constant / zero / mean velocity baselines). --config is a
FeatureConfig JSON; --set overrides single fields; --resume continues from
a run's latest checkpoint (its config.json is the default config).

`features` writes per-frame features of a video: take.npz with "features"
(T, D), "head_vels_pred" (T, 6) and, with --camera, the camera track
("camera_time", "camera_pose", "camera_vels"); a camera-fused encoder
(trained with `camera_window` > 0) needs --camera, its input. Several
videos, or folders of them, give FOLDER/<video name>.npz each (with the
tracks CSV_FOLDER/<video name>.csv), a progress bar over the videos.
With --dataset it writes
DIR/features.pkl for every take of a dataset instead. The checkpoint
defaults to the repository's assets/features/.

`egokin.commands.train` adds `train features` with
`add_train_features_parser(train_subparsers)`; `register(subparsers)` adds
the top-level `features` command.
"""

from __future__ import annotations

import argparse
import os


def _train(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  from egokin.features import train as train_lib
  # pylint: enable=import-outside-toplevel
  if args.config is not None:
    config = train_lib.load_config(args.config)
  elif args.resume is not None:
    config = train_lib.load_config(
        os.path.join(args.resume, train_lib.CONFIG_FILE))
  else:
    config = train_lib.FeatureConfig()
  config = train_lib.apply_overrides(config, args.set or ())
  ev = train_lib.train(config, args.data, args.out, resume=args.resume,
                       progress=not args.quiet)
  print(f"step {ev['step']}: held-out head-velocity RMSE on {ev['frames']} "
        f"frames of {len(ev['takes'])} takes")
  print(f"{'method':<25} {'linear m/s':>11} {'angular rad/s':>14} "
        f"{'standardized':>13}")
  for k in ("cnn",) + train_lib.BASELINES:
    if k not in ev:
      continue
    r = ev[k]
    print(f"{k:<25} {r['linear']:>11.4f} {r['angular']:>14.4f} "
          f"{r['standardized']:>13.4f}")
  print(f"wrote {os.path.join(args.out, train_lib.EVAL_FILE)}")
  return 0


def _features(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  from egokin.features import extract
  # pylint: enable=import-outside-toplevel
  if bool(args.video) == (args.dataset is not None):
    raise ValueError("give either VIDEO ... (with --out) or --dataset DIR")
  if args.video and args.out is None:
    raise ValueError("--out is required with a VIDEO (take.npz, or a folder "
                     "for several videos or a folder of them)")
  batch = len(args.video) > 1 or any(os.path.isdir(v) for v in args.video)
  if args.video and not batch and not os.path.exists(args.video[0]):
    raise FileNotFoundError(f"{args.video[0]}: no such video file")
  if batch and args.camera is not None and not os.path.isdir(args.camera):
    raise ValueError(f"--camera {args.camera}: with several videos, a folder "
                     "of <video name>.csv tracks")
  encoder = extract.load_encoder(args.checkpoint)
  if args.dataset is not None:
    path = extract.write_dataset_features(args.dataset, encoder)
    print(f"wrote {path}")
    return 0
  if batch:
    outs = extract.write_videos_features(encoder, args.video, args.out,
                                         args.camera, args.flow_cache)
    print(f"wrote {len(outs)} feature files to {args.out}")
    return 0
  arrays = extract.write_video_features(encoder, args.video[0], args.out,
                                        args.camera, args.flow_cache)
  t, d = arrays["features"].shape
  msg = f"wrote {args.out}: {t} frames x {d} features"
  if "camera_pose" in arrays:
    m = arrays["camera_pose"].shape[0]
    msg += f", camera track {m} frames"
    if m != t:
      msg += f" (note: the video has {t})"
  print(msg)
  return 0


def add_train_features_parser(train_subparsers) -> argparse.ArgumentParser:
  """Adds `features` to the `egokin train` subparsers; returns its parser."""
  p = train_subparsers.add_parser(
      "features", help="train the optical-flow feature CNN",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--data", required=True,
                 help="dataset directory (egokin synth dataset)")
  p.add_argument("--config", default=None,
                 help="FeatureConfig JSON (e.g. experiments/features_cpu.json)")
  p.add_argument("--set", action="append", metavar="KEY=VALUE",
                 help="override one config field (repeatable)")
  p.add_argument("--resume", default=None, metavar="RUN",
                 help="continue from this run's latest checkpoint")
  p.add_argument("--out", required=True, help="run directory")
  p.add_argument("--quiet", action="store_true", help="no progress bar")
  p.set_defaults(func=_train)
  return p


def register(subparsers) -> argparse.ArgumentParser:
  """Adds the top-level `features` command; returns its parser."""
  p = subparsers.add_parser(
      "features", help="per-frame flow features of a video or a dataset",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("video", nargs="*", default=[], metavar="VIDEO",
                 help="a video file (resized, resampled to 30 fps), or "
                 "several, or folders of them")
  p.add_argument("--camera", default=None, metavar="CSV",
                 help="camera trajectory CSV (time,x,y,z,qw,qx,qy,qz); "
                 "required by a camera-fused encoder (camera_window > 0); "
                 "with several videos, a folder of <video name>.csv")
  p.add_argument("--checkpoint", default=None, metavar="RUN",
                 help="feature checkpoint directory (default: the shipped "
                      "assets/features/)")
  p.add_argument("--out", default=None, help="output .npz; with several "
                 "videos, a folder for <video name>.npz")
  p.add_argument("--flow-cache", default=None, metavar="DIR",
                 help="cache each video's optical flow here (reused while "
                 "the file and the flow settings are unchanged)")
  p.add_argument("--dataset", default=None, metavar="DIR",
                 help="instead: features of every take of a dataset")
  p.set_defaults(func=_features)
  return p
