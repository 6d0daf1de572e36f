"""`egokin synth dataset`: an egocentric dataset from a motion library.

    egokin synth dataset --motions LIB.npz --out DIR [--size 64]
                         [--domain mocap|real] [--camera-noise PRESET]
                         [--camera-error KEY=VALUE ...]
                         [--object-noise PRESET] [--object-error KEY=VALUE ...]
                         [--limit N]
                         [--kinds walk,sit]
                         [--seed S] [--features CHECKPOINT]

Renders each clip's head-camera video, computes its optical flow (cached),
a VIO-like camera track (CSV) and object pose estimates, and writes the
takes in the authors' layout with the library's train / test split and a
manifest (`egokin.dataset`). The error models are presets
(camera: none, vio, vio_strong, disabled: the no-camera ablation; objects:
none, detector, detector_strong) with --camera-error / --object-error
overrides of their fields (`CameraErrorConfig`: pos_drift, yaw_drift,
pos_noise, rot_noise; `ObjectNoiseConfig`: pos_std, yaw_std, dropout, ...),
recorded resolved in the manifest. --kinds renders only the clips whose names
start with one of the given prefixes; each is the take the whole library's
dataset would hold (its seeds are its library index's). With --features, per-frame flow features of the
feature CNN checkpoint are extracted into DIR/features.pkl.

`egokin.commands.synth` adds it with `add_dataset_parser(synth_subparsers)`.
"""

from __future__ import annotations

import argparse
import sys

from egokin.observe.camera import CAMERA_ERROR_PRESETS
from egokin.observe.objects import OBJECT_NOISE_PRESETS


def _run(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  from egokin import dataset
  from egokin.motion import library
  from egokin.observe import render
  # pylint: enable=import-outside-toplevel

  config = dataset.DatasetConfig(
      size=args.size, domain=args.domain, camera_noise=args.camera_noise,
      object_noise=args.object_noise, seed=args.seed, limit=args.limit,
      camera_error=tuple(args.camera_error),
      object_error=tuple(args.object_error),
      kinds=(tuple(k for k in args.kinds.split(",") if k)
             if args.kinds else None))
  lib = library.load(args.motions)
  if args.features is not None:
    from egokin.features import extract  # pylint: disable=import-outside-toplevel
    encoder = extract.load_encoder(args.features)  # fail before rendering
  try:
    manifest = dataset.build_dataset(lib, args.out, config,
                                     motions_path=args.motions)
  except render.RenderBackendError as e:
    print(f"egokin synth dataset: error: {e}", file=sys.stderr)
    return 2
  n_train = sum(f.split == "train" for f in manifest.takes.values())
  print(f"wrote {len(manifest.takes)} takes ({n_train} train, "
        f"{len(manifest.takes) - n_train} test, {args.size}x{args.size}) to "
        f"{args.out}")
  if args.features is not None:
    path = extract.write_dataset_features(args.out, encoder)
    print(f"wrote features to {path}")
  return 0


def add_dataset_parser(synth_subparsers) -> argparse.ArgumentParser:
  """Adds `dataset` to the `egokin synth` subparsers; returns its parser."""
  p = synth_subparsers.add_parser(
      "dataset", help="render an egocentric dataset of a motion library",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--motions", required=True,
                 help="motion library .npz (egokin synth motions)")
  p.add_argument("--out", required=True, help="dataset directory")
  p.add_argument("--size", type=int, default=64,
                 help="square image / flow size in pixels (default 64)")
  p.add_argument("--domain", choices=("mocap", "real"), default="mocap",
                 help="appearance palette of the rooms (default mocap)")
  p.add_argument("--camera-noise", choices=sorted(CAMERA_ERROR_PRESETS),
                 default="vio",
                 help="camera track error preset (default vio; disabled: "
                      "no camera input)")
  p.add_argument("--camera-error", action="append", default=[],
                 metavar="KEY=VALUE",
                 help="override a field of the camera preset (repeatable), "
                      "e.g. pos_drift=0.02")
  p.add_argument("--object-noise", choices=sorted(OBJECT_NOISE_PRESETS),
                 default="detector",
                 help="object pose error preset (default detector)")
  p.add_argument("--object-error", action="append", default=[],
                 metavar="KEY=VALUE",
                 help="override a field of the object preset (repeatable), "
                      "e.g. dropout=0.2")
  p.add_argument("--limit", type=int, default=None,
                 help="only the first N clips")
  p.add_argument("--kinds", default=None, metavar="PREFIXES",
                 help="only clips whose names start with one of these "
                 "(comma-separated, e.g. walk,sit), seeded as in the whole "
                 "library's dataset")
  p.add_argument("--seed", type=int, default=0,
                 help="seed of rooms and noise (default 0)")
  p.add_argument("--features", default=None, metavar="CHECKPOINT",
                 help="also extract flow features with this checkpoint")
  p.set_defaults(func=_run)
  return p
