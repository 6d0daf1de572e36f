"""A compact Alg. 2 training set: some takes of a dataset, with features.

    python experiments/dyna_data.py DATASET_DIR [DATASET_DIR ...] OUT.pkl
        [--kinds walk,sit] [--split train] [--max-takes N]
        [--checkpoint FEATURES_RUN] [--meta META.yml]

Dynamics-regulated training (`egokin train kinpoly --stage dyna`) reads only
the per-frame states, the camera track, the object pose, the action and the
image features of each take; the videos and flows of an `egokin synth
dataset` directory (hundreds of MB) are not needed. This writes those keys
of the chosen takes (name prefix in --kinds, of --split) as float32 to one
authors'-layout pickle, with `of_features` extracted by the shipped flow
encoder (assets/features, what `egokin synth splits --features auto` uses)
from the takes' flows, so a GPU call can carry the set (the session's
carry limit is 64 MiB) and train on the takes the shipped controller can
track (walk and sit, assets/uhc). Without a meta file every take of the
pickle trains. --meta also writes a meta file putting every chosen take in
--split (a held-out set for `egokin report --data OUT.pkl,meta=META.yml`);
with --split all, the dataset's own train / test splits of the chosen takes
(`egokin train posereg --data OUT.pkl,meta=META.yml` trains on the one and
evaluates on the other). Several dataset directories join into one set,
each with its own splits; the takes of the second and later ones are
renamed NAME.DIRNAME (the kind prefix stays first), so two libraries'
`sit-0003` stay apart.
"""
import argparse
import os
import sys

import numpy as np

from egokin import dataset as dataset_lib
from egokin.features import extract
from egokin.motion import authors

KEYS = ("qpos", "qvel", "head_pose", "head_vels", "cam_pose", "cam_vels",
        "obj_pose", "obj_head_relative_poses", "obj_pose_gt",
        "action_one_hot")


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("datasets", nargs="+",
                 help="`egokin synth dataset` directories")
  p.add_argument("out", help="the pickle to write")
  p.add_argument("--kinds", default="walk,sit",
                 help="take-name prefixes to keep (default walk,sit)")
  p.add_argument("--split", default="train", choices=("train", "test", "all"))
  p.add_argument("--max-takes", type=int, default=0,
                 help="at most N takes of each kind (0: all)")
  p.add_argument("--meta", default=None,
                 help="also write this meta file (the takes in --split)")
  p.add_argument("--checkpoint", default=None,
                 help="features run (default the shipped assets/features)")
  args = p.parse_args(argv)
  kinds = tuple(k for k in args.kinds.split(",") if k)
  encoder = extract.load_encoder(args.checkpoint)
  takes, train, test = {}, [], []
  per_kind = {k: 0 for k in kinds}
  for i, path in enumerate(args.datasets):
    ds, manifest = dataset_lib.load_dataset(path)
    names = ds.takes if args.split == "all" else getattr(ds, args.split)
    tag = "" if i == 0 else "." + os.path.basename(os.path.normpath(path))
    chosen = []
    for n in names:
      kind = n.split("-", 1)[0]
      if kind in per_kind and (not args.max_takes
                               or per_kind[kind] < args.max_takes):
        chosen.append(n)
        per_kind[kind] += 1
    if not chosen:
      print(f"{path}: no {args.split} take named {kinds}-*",
            file=sys.stderr)
      return 1
    for n in chosen:
      take = ds.takes[n]
      out = {k: np.asarray(take[k], np.float32) for k in KEYS if k in take}
      out["obj_class"] = int(take["obj_class"])
      phi, _ = extract.encode_flow(encoder,
                                   dataset_lib.take_flow(manifest.takes[n]),
                                   take.get("cam_vels"))
      out[authors.FEATURES_KEY] = np.asarray(phi, np.float32)
      if n + tag in takes:
        print(f"{path}: take {n + tag} twice (the same directory "
              "given twice?)", file=sys.stderr)
        return 1
      takes[n + tag] = out
      (train if n in ds.train else test).append(n + tag)
  if args.meta is None:
    split = {}
  elif args.split == "all":  # each dataset's own splits of its takes
    split = {"meta_path": args.meta, "train": train, "test": test}
  else:
    split = {"meta_path": args.meta, args.split: list(takes)}
  authors.write_authors_dataset(args.out, takes, **split)
  frames = sum(t["qpos"].shape[0] for t in takes.values())
  print(f"{args.out}: {len(takes)} takes ({per_kind}), {frames} frames, "
        f"{os.path.getsize(args.out) / 2**20:.1f} MiB")
  return 0


if __name__ == "__main__":
  sys.exit(main())
