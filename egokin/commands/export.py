"""`egokin export uhc|kinpoly|posereg|egopose|features`: a trained stage as a small
shipped asset.

    egokin export uhc --run RUN [--out assets/uhc] [--eval EVAL.json]
    egokin export kinpoly --run RUN [--out assets/kinpoly/<stage>]
    egokin export posereg --run RUN [--out assets/posereg]
    egokin export egopose --run RUN [--out assets/egopose]
    egokin export features --run RUN --out DIR

Writes OUT/uhc.npz (policy weights and observation statistics, float32)
and OUT/uhc.json (sizes, action mapping, and provenance: the run's config
and iteration, and the evaluation summary if given), which
`egokin.policies.uhc.load_uhc`, `egokin eval uhc --checkpoint OUT` and the
later stages read.

`export kinpoly` writes an Alg. 1 (sl) or Alg. 2 (dyna) run's newest
weights without the optimiser state (`egokin.train.kinpoly_sl.export_kinpoly`):
OUT/kinpoly.npz, OUT/config.json, OUT/export.json (stage, run, eval.json).

`export posereg` writes a PoseReg baseline run's newest network weights and
standardisation (`egokin.train.posereg.export_posereg`): OUT/posereg.npz,
OUT/config.json, OUT/export.json; the report's posereg method reads
assets/posereg by default.

`export egopose` writes an EgoPose baseline run's newest policy, value and
observation normaliser (`egokin.train.egopose.export_egopose`):
OUT/egopose.npz, OUT/run.json (data.posereg relative to OUT),
OUT/egopose.json, OUT/export.json; the report's egopose method reads
assets/egopose by default.

`export features` writes a feature-CNN run's latest checkpoint for inference
(`egokin.features.train.export_checkpoint`: params and normalisation, no
optimiser state; config.json and eval.json beside), the form of the shipped
assets/features/, which `egokin features --checkpoint OUT` reads.
"""

from __future__ import annotations


def _export_uhc(args) -> int:
  import json
  import os

  from egokin.policies import uhc as uhc_lib
  out = args.out or uhc_lib.DEFAULT_DIR
  uhc = uhc_lib.from_run(args.run)
  extra = {}
  if args.eval:
    with open(args.eval) as f:
      result = json.load(f)
    iteration = json.loads(dict(uhc.info)["provenance"])["iteration"]
    if result.get("iteration") != iteration:
      raise ValueError(
          f"{args.eval}: key 'iteration' is {result.get('iteration')}, but "
          f"the newest checkpoint of {args.run} is iteration {iteration}: "
          f"evaluate it first (egokin eval uhc --checkpoint {args.run} "
          f"--json {args.eval})")
    extra["eval"] = {k: result.get(k) for k in ("backend", "split",
                                                 "iteration", "summary")}
  uhc_lib.save_uhc(out, uhc, extra=extra)
  size = sum(os.path.getsize(os.path.join(out, f))
             for f in ("uhc.npz", "uhc.json"))
  print(f"egokin export uhc: {args.run} -> {out} ({size / 1e6:.1f} MB)")
  return 0


def _export_kinpoly(args) -> int:
  import os

  from egokin.estimate import DEFAULT_KINPOLY, FALLBACK_KINPOLY
  from egokin.train import kinpoly_sl
  stage = kinpoly_sl.run_stage(args.run)
  out = args.out or (DEFAULT_KINPOLY if stage == "dyna" else FALLBACK_KINPOLY)
  kinpoly_sl.export_kinpoly(args.run, out)
  size = sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out))
  print(f"egokin export kinpoly: {args.run} ({stage}) -> {out} "
        f"({size / 1e6:.1f} MB)")
  return 0


def _export_features(args) -> int:
  import os

  from egokin.features import train as features_train
  out = features_train.export_checkpoint(args.run, args.out)
  size = sum(os.path.getsize(os.path.join(d, f))
             for d, _, files in os.walk(out) for f in files)
  print(f"egokin export features: {args.run} -> {out} ({size / 1e6:.1f} MB)")
  return 0


def _export_baseline(args) -> int:
  """`export posereg` / `export egopose`: a baseline run -> its default
  asset folder (the report's method reads it)."""
  import os

  from egokin.baselines.methods import DEFAULTS
  from egokin.train import egopose, posereg
  export = {"posereg": posereg.export_posereg,
            "egopose": egopose.export_egopose}[args.export_command]
  out = args.out or DEFAULTS[args.export_command]
  meta = export(args.run, out)
  size = sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out))
  print(f"egokin export {args.export_command}: {args.run} (step "
        f"{meta['step']}) -> {out} ({size / 1e6:.1f} MB)")
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser("export", help="export a trained stage as an "
                            "asset")
  sub = p.add_subparsers(dest="export_command", metavar="STAGE")
  sub.required = True
  u = sub.add_parser("uhc", help="a UHC run's controller")
  u.add_argument("--run", required=True, help="`egokin train uhc` run dir")
  u.add_argument("--out", help="directory (default: assets/uhc)")
  u.add_argument("--eval", help="`egokin eval uhc --json` result to record")
  u.set_defaults(func=_export_uhc)
  k = sub.add_parser("kinpoly", help="a kinematic-policy run's weights")
  k.add_argument("--run", required=True,
                 help="`egokin train kinpoly` run dir (sl or dyna)")
  k.add_argument("--out", help="directory (default: assets/kinpoly/sl or "
                 "assets/kinpoly/dyna, by the run's stage)")
  k.set_defaults(func=_export_kinpoly)
  r = sub.add_parser("posereg", help="a PoseReg baseline run's weights")
  r.add_argument("--run", required=True, help="`egokin train posereg` run dir")
  r.add_argument("--out", help="directory (default: assets/posereg, the "
                 "report's posereg method's default)")
  r.set_defaults(func=_export_baseline)
  e = sub.add_parser("egopose", help="an EgoPose baseline run's networks")
  e.add_argument("--run", required=True, help="`egokin train egopose` run dir")
  e.add_argument("--out", help="directory (default: assets/egopose, the "
                 "report's egopose method's default; keep it beside the "
                 "run's PoseReg export: the path to it is stored relative)")
  e.set_defaults(func=_export_baseline)
  f = sub.add_parser("features", help="a feature-CNN run's encoder")
  f.add_argument("--run", required=True,
                 help="`egokin train features` run dir")
  f.add_argument("--out", required=True,
                 help="directory (assets/features/ is the shipped default "
                 "encoder)")
  f.set_defaults(func=_export_features)
