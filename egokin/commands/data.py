"""`egokin data`: build and inspect motion libraries.

    egokin data import-amass DIR OUT [--test-fraction F] [--seed S]
    egokin data info LIB.npz

`import-amass` walks DIR for AMASS .npz files (SMPL, SMPL-H or SMPL-X; only
the mean body shape is used, `betas` / `gender` are ignored), resamples them
to 30 fps and writes one motion library to OUT. Unreadable files are skipped
and listed with the reason; the exit status is 0 when at least one file was
imported. `info` prints a library's clips, frames, actions and splits.
"""

from __future__ import annotations

import argparse
import collections


def _import_amass(args: argparse.Namespace) -> int:
  from egokin.motion import amass
  lib, skipped = amass.import_amass_dir(
      args.dir, args.out, test_fraction=args.test_fraction, seed=args.seed,
      progress=not args.no_progress)
  frames = int(lib.lengths.sum())
  print(f"imported {lib.num_clips} clips, {frames} frames "
        f"({frames / 30.0 / 60.0:.1f} min at 30 fps) -> {args.out}")
  print(f"skipped {len(skipped)} files" + (":" if skipped else ""))
  for path, reason in skipped:
    print(f"  {path}: {reason}")
  return 0


def _info(args: argparse.Namespace) -> int:
  import numpy as np
  from egokin.motion import library
  from egokin.motion.clip import ACTIONS
  lib = library.load(args.lib)
  lengths = np.asarray(lib.lengths)
  print(f"{args.lib}: {lib.num_clips} clips, {int(lengths.sum())} frames "
        f"(longest {lib.max_len}, shortest {int(lengths.min())}, 30 fps)")
  counts = collections.Counter(ACTIONS[int(a)] for a in lib.action_id)
  print("actions: " + ", ".join(f"{a}={counts[a]}" for a in ACTIONS))
  for split in ("train", "test"):
    idx = lib.indices(split)
    print(f"{split}: {len(idx)} clips, {int(lengths[idx].sum())} frames")
  return 0


def register(subparsers) -> None:
  """Adds the `data` subcommand to the `egokin` parser."""
  p = subparsers.add_parser(
      "data", help="motion libraries: import AMASS, inspect",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  sub = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
  sub.required = True
  imp = sub.add_parser("import-amass",
                       help="AMASS .npz tree -> one motion library .npz")
  imp.add_argument("dir", help="directory of AMASS .npz files (searched "
                   "recursively)")
  imp.add_argument("out", help="library .npz to write")
  imp.add_argument("--test-fraction", type=float, default=0.2,
                   help="fraction of clips in the test split (default 0.2)")
  imp.add_argument("--seed", type=int, default=0, help="split seed")
  imp.add_argument("--no-progress", action="store_true",
                   help="no progress bar")
  imp.set_defaults(func=_import_amass)
  info = sub.add_parser("info", help="summary of a motion library .npz")
  info.add_argument("lib", help="library .npz (from import-amass)")
  info.set_defaults(func=_info)
