"""`egokin synth ...`: procedural data.

    egokin synth motions --n N --seed S --out DIR [--kinds walk,run,...]
                         [--min-seconds A --max-seconds B]

`motions` writes DIR/motions.npz (`egokin.motion.library.save`, seeded
train / test split by clip) and DIR/quality.json (FS / PT per kind, measured
with `egokin.metrics`). Deterministic for a seed.

More `synth` subcommands live in their own modules: `register` imports each
module of `SUBCOMMAND_HOOKS` that exists and calls the named function with
the `synth` subparsers object (`egokin.commands.video.add_video_parser` adds
`egokin synth video`); a new one is one more (module, function) entry.
"""

from __future__ import annotations

import argparse
from egokin.commands import call_hooks
from pathlib import Path

# Optional (module, function) pairs adding `synth` subcommands: fn(sub).
SUBCOMMAND_HOOKS = (("egokin.commands.video", "add_video_parser"),
                    ("egokin.commands.dataset", "add_dataset_parser"),
                    ("egokin.commands.splits", "add_splits_parser"))


def _parse_kinds(text: str) -> tuple[str, ...]:
  from egokin.motion.synth import KINDS
  kinds = tuple(k.strip() for k in text.split(",") if k.strip())
  bad = [k for k in kinds if k not in KINDS]
  if bad or not kinds:
    raise ValueError(f"--kinds {text!r}: unknown kinds {bad}; expected a "
                     f"comma-separated subset of {','.join(KINDS)}")
  return kinds


def _motions(args: argparse.Namespace) -> int:
  import numpy as np
  from tqdm import tqdm

  from egokin.io import atomic_write_json
  from egokin.motion import library
  from egokin.motion import synth
  from egokin.motion.synth import quality

  if args.n < 1:
    raise ValueError(f"--n must be >= 1, got {args.n}")
  kinds = _parse_kinds(args.kinds)
  specs = synth.clip_specs(args.n, args.seed, kinds)
  clips, per_kind = [], {k: [] for k in kinds}
  for i, (kind, s) in enumerate(tqdm(specs, desc="synth motions",
                                     unit="clip")):
    clip = synth.synthesize(kind, s, args.min_seconds, args.max_seconds,
                            name=f"{kind}-{i:04d}")
    clips.append(clip)
    per_kind[kind].append(quality.measure(clip))
  lib = library.from_clips(clips, test_fraction=args.test_fraction,
                           seed=args.seed)
  out = Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  library.save(lib, str(out / "motions.npz"))
  report = {"n": args.n, "seed": args.seed, "kinds": {}}
  for kind, rows in per_kind.items():
    if not rows:
      continue
    fs = np.array([r["fs_mm"] for r in rows])
    pt = np.array([r["pt_mm"] for r in rows])
    low = np.array([r["min_foot_z_mm"] for r in rows])
    report["kinds"][kind] = {
        "clips": len(rows), "fs_mm_mean": float(fs.mean()),
        "fs_mm_max": float(fs.max()), "pt_mm_mean": float(pt.mean()),
        "pt_mm_max": float(pt.max()), "min_foot_z_mm": float(low.min())}
  all_rows = [r for rows in per_kind.values() for r in rows]
  report["all"] = {
      "fs_mm_mean": float(np.mean([r["fs_mm"] for r in all_rows])),
      "pt_mm_mean": float(np.mean([r["pt_mm"] for r in all_rows])),
      "frames": int(sum(c.num_frames for c in clips)),
      "train": int(len(lib.indices("train"))),
      "test": int(len(lib.indices("test")))}
  atomic_write_json(out / "quality.json", report, sort_keys=True)
  print(f"wrote {out / 'motions.npz'} ({args.n} clips, "
        f"{report['all']['frames']} frames) and {out / 'quality.json'}")
  print(f"{'kind':<8} {'clips':>5} {'FS mm':>8} {'PT mm':>8}")
  for kind, r in report["kinds"].items():
    print(f"{kind:<8} {r['clips']:>5} {r['fs_mm_mean']:>8.3f} "
          f"{r['pt_mm_mean']:>8.3f}")
  return 0


def register(subparsers) -> argparse._SubParsersAction:
  """Adds `synth` (with its `motions` subcommand) to the `egokin` parser and
  returns the `synth` subparsers object."""
  p = subparsers.add_parser("synth", help="procedural motions (and more)")
  sub = p.add_subparsers(dest="synth_command", metavar="SUBCOMMAND")
  sub.required = True
  m = sub.add_parser("motions", help="synthesize a motion library",
                     description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
  m.add_argument("--n", type=int, required=True, help="number of clips")
  m.add_argument("--seed", type=int, default=0)
  m.add_argument("--out", required=True, help="output directory")
  m.add_argument("--kinds", default="walk,run,crouch,sit,step,push,avoid",
                 help="comma-separated kinds (round-robin)")
  m.add_argument("--min-seconds", type=float, default=6.0)
  m.add_argument("--max-seconds", type=float, default=12.0)
  m.add_argument("--test-fraction", type=float, default=0.2)
  m.set_defaults(func=_motions)
  call_hooks(SUBCOMMAND_HOOKS, sub)
  return sub
