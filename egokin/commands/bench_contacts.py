"""`egokin bench contacts`: candidate contacts and constraint rows per model.

    egokin bench contacts [--groups] [--json OUT]

One row per scene (the humanoid alone, with each object, with all four),
and with --groups the grouped env of experiments/uhc_h100_grouped.json's
library (per group and averaged over its envs); `egokin.bench.contacts`.
"""

from __future__ import annotations

import datetime

SCENES = ((), ("chair",), ("box",), ("obstacle",), ("platform",),
          ("chair", "box", "obstacle", "platform"))


def _run(args) -> int:
  from egokin.bench import contacts
  from egokin.bench import physics as bp
  from egokin.io import atomic_write_json
  out = {"device": bp.device_name(), "date": datetime.date.today().isoformat(),
         "models": []}
  print(f"# {out['device']}  {out['date']}")
  for objs in SCENES:
    r = contacts.model_sizes(objs)
    out["models"].append(r)
    print(f"{'+'.join(objs) or 'humanoid alone':<32} contacts={r['contacts']:<5}"
          f" rows={r['rows']}", flush=True)
  if args.groups:
    from egokin.envs.grouped import GroupedImitationEnv
    from egokin.train import uhc
    run = uhc.load_run_config(args.config, [])
    lib = uhc.load_motions(run.motions)
    idx = lib.indices("train")
    env = GroupedImitationEnv(lib.subset(idx), uhc.make_env_config(run.env),
                              num_envs=args.envs or run.ppo.num_envs)
    g = contacts.grouped_sizes(env)
    out["grouped"] = {"config": args.config, **g}
    for r in g["groups"]:
      print(f"group {'+'.join(r['objects']) or '(none)':<26} envs={r['envs']:<5}"
            f" contacts={r['contacts']:<5} rows={r['rows']}")
    print(f"grouped, mean over {g['envs']} envs: contacts="
          f"{g['mean_contacts']:.0f} rows={g['mean_rows']:.0f}")
  if args.json:
    atomic_write_json(args.json, out)
  return 0


def register(sub) -> None:
  p = sub.add_parser("contacts", help="candidate contacts / constraint rows "
                     "of each scene's MJX model")
  p.add_argument("--groups", action="store_true",
                 help="also the grouped env of --config's library")
  p.add_argument("--config", default="experiments/uhc_h100_grouped.json",
                 help="UHC run config for --groups")
  p.add_argument("--envs", type=int, default=0,
                 help="envs of the grouped env (default: the config's)")
  p.add_argument("--json", help="write the results here")
  p.set_defaults(func=_run)
