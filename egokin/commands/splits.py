"""`egokin synth splits`: the MoCap-like and the real-world-like test splits.

    egokin synth splits --out DIR [--n-train N --n-test M] [--n-real K]
                        [--size S] [--seed SEED]
                        [--min-seconds A --max-seconds B] [--max-frames F]
                        [--features auto|none|CHECKPOINT]

Writes DIR/mocap/ (N train + M test takes: studio rooms, VIO camera error,
detector object error) and DIR/real/ (K test-only takes with a domain
shift: home rooms and lighting, 3x camera / object errors, interaction-heavy
motions at other subjects' tempos), each an `egokin synth dataset`
directory with its motions.npz, and DIR/splits.json recording every
setting (`egokin.splits`). Defaults: the paper's 212 / 54 and 183 takes.
--features auto extracts features with the shipped checkpoint when its flow
size equals --size (64), none skips them, a path names a checkpoint.

`egokin.commands.synth` adds it with `add_splits_parser(synth_subparsers)`.
"""

from __future__ import annotations

import argparse
import sys


def _encoder(spec: str, size: int):
  """The feature encoder of --features (None: no features)."""
  # pylint: disable=import-outside-toplevel
  from egokin.features import extract
  # pylint: enable=import-outside-toplevel
  if spec == "none":
    return None
  if spec == "auto":
    path = extract.default_checkpoint()
    if path is None:
      print("no shipped feature checkpoint: writing no features")
      return None
    encoder = extract.load_encoder(path)
    fc = encoder.config.flow_config()
    if (fc.width, fc.height) != (size, size):
      print(f"the shipped feature checkpoint reads {fc.width}x{fc.height} "
            f"flow, not {size}x{size}: writing no features")
      return None
    return encoder
  return extract.load_encoder(spec)


def _run(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  from egokin import splits
  from egokin.observe import render
  # pylint: enable=import-outside-toplevel
  encoder = _encoder(args.features, args.size)  # fail before rendering
  try:
    manifest = splits.build_splits(
        args.out, args.n_train, args.n_test, args.n_real, size=args.size,
        seed=args.seed, min_seconds=args.min_seconds,
        max_seconds=args.max_seconds, max_frames=args.max_frames,
        encoder=encoder,
        progress=not args.no_progress)
  except render.RenderBackendError as e:
    print(f"egokin synth splits: error: {e}", file=sys.stderr)
    return 2
  for name, d in manifest["datasets"].items():
    print(f"{name}: {d['n_train']} train + {d['n_test']} test takes "
          f"({d['split']['domain']} rooms, camera {d['split']['camera_noise']}"
          f", objects {d['split']['object_noise']}) in {args.out}/{d['dir']}"
          + ("" if d["features"] is None else ", with features"))
  return 0


def add_splits_parser(synth_subparsers) -> argparse.ArgumentParser:
  """Adds `splits` to the `egokin synth` subparsers; returns its parser."""
  p = synth_subparsers.add_parser(
      "splits", help="the MoCap-like and real-world-like datasets",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True, help="output directory")
  p.add_argument("--n-train", type=int, default=212,
                 help="MoCap-like training takes (default 212)")
  p.add_argument("--n-test", type=int, default=54,
                 help="MoCap-like test takes (default 54)")
  p.add_argument("--n-real", type=int, default=183,
                 help="real-world-like test takes (default 183; 0 writes no real/)")
  p.add_argument("--size", type=int, default=64,
                 help="square image / flow size in pixels (default 64)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--min-seconds", type=float, default=6.0)
  p.add_argument("--max-seconds", type=float, default=12.0)
  p.add_argument("--max-frames", type=int, default=None,
                 help="cut every take to its first F frames (quick looks)")
  p.add_argument("--features", default="auto",
                 help="auto (shipped checkpoint if its flow size fits), "
                 "none, or a checkpoint directory")
  p.add_argument("--no-progress", action="store_true")
  p.set_defaults(func=_run)
  return p
