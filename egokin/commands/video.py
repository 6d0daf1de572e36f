"""`egokin synth video`: render head-camera videos of a motion library.

    egokin synth video --motions LIB.npz --out DIR [--size 64 | --size WxH]
                       [--preview]
                       [--limit N] [--domain mocap|real] [--seed S]

Writes DIR/<take>.mp4 (egocentric, 30 fps), DIR/<take>_third.mp4 with
--preview, and DIR/videos.json (one record per take: files, frames, size,
seed, domain). Take i's scene seed is derived from (S, i), so a take's room
does not depend on --limit.

`egokin.commands.synth` adds it with `add_video_parser(synth_subparsers)`.
"""

from __future__ import annotations

import argparse
import os
import sys


def take_seed(seed: int, index: int) -> int:
  """The scene seed of take `index` under the run seed `seed`."""
  import numpy as np  # pylint: disable=import-outside-toplevel
  return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def image_size(text: str) -> tuple[int, int]:
  """(width, height) of "N" (a square) or "WxH", both positive (argparse
  type of --size)."""
  parts = text.lower().split("x")
  try:
    w, h = (int(parts[0]),) * 2 if len(parts) == 1 else map(int, parts)
  except ValueError:
    w = h = 0
  if len(parts) > 2 or w <= 0 or h <= 0:
    raise argparse.ArgumentTypeError(
        f"{text!r}: expected a positive size N (square) or WxH, e.g. 320x240")
  return w, h


def _run(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  import tqdm

  from egokin.io import atomic_write_json
  from egokin.motion import library
  from egokin.observe import render
  # pylint: enable=import-outside-toplevel

  width, height = args.size
  if args.limit is not None and args.limit <= 0:
    raise ValueError(f"--limit must be positive, got {args.limit}")
  render.palette(args.domain)
  lib = library.load(args.motions)
  takes = render.takes_from_library(lib, args.limit)
  os.makedirs(args.out, exist_ok=True)
  try:
    render.select_gl_backend()
  except render.RenderBackendError as e:
    print(f"egokin synth video: error: {e}", file=sys.stderr)
    return 2
  records = []
  for i, take in enumerate(tqdm.tqdm(takes, desc="rendering", unit="take")):
    records.append(render.write_take_videos(
        take, args.out, seed=take_seed(args.seed, i), domain=args.domain,
        width=width, height=height, preview=args.preview))
  atomic_write_json(os.path.join(args.out, "videos.json"),
                    {"motions": os.path.abspath(args.motions),
                     "domain": args.domain, "seed": args.seed,
                     "takes": records})
  print(f"wrote {len(records)} video{'s' if len(records) != 1 else ''} "
        f"({width}x{height}, 30 fps) to {args.out}")
  return 0


def add_video_parser(synth_subparsers) -> argparse.ArgumentParser:
  """Adds `video` to the `egokin synth` subparsers; returns its parser."""
  p = synth_subparsers.add_parser(
      "video", help="render head-camera videos of a motion library")
  p.add_argument("--motions", required=True,
                 help="motion library .npz (egokin.motion.library.save)")
  p.add_argument("--out", required=True, help="output directory")
  p.add_argument("--size", type=image_size, default=(224, 224),
                 metavar="N|WxH", help="image size in pixels: N for a "
                 "square, or width x height (default 224)")
  p.add_argument("--preview", action="store_true",
                 help="also write a third-person preview <take>_third.mp4")
  p.add_argument("--limit", type=int, default=None,
                 help="render only the first N takes")
  p.add_argument("--domain", choices=("mocap", "real"), default="mocap",
                 help="appearance palette of the rooms (default mocap)")
  p.add_argument("--seed", type=int, default=0,
                 help="seed of the scene variation (default 0)")
  p.set_defaults(func=_run)
  return p
