"""`egokin train uhc`: PPO training of the Universal Humanoid Controller."""

from __future__ import annotations


def _train(args) -> int:
  from egokin.train import uhc
  cfg = uhc.load_run_config(args.config, args.set)
  resume = args.resume if args.resume else None
  ts, history = uhc.run(cfg, args.out, resume=resume, init=args.init or None)
  if history:
    it, m = history[-1]
    keys = [k for k in ("episode/return", "episode/length", "env/reward")
            if k in m]
    print(f"iteration {it}: " + ", ".join(f"{k}={m[k]:.3f}" for k in keys))
  print(f"checkpoints in {args.out}")
  return 0


def add_parser(train_sub) -> None:
  p = train_sub.add_parser("uhc", help="train the humanoid controller (PPO)")
  p.add_argument("--config", help="run config JSON (experiments/uhc_*.json)")
  p.add_argument("--set", action="append", default=[],
                 metavar="SECTION.KEY=VALUE",
                 help="override, e.g. ppo.num_envs=16 or env.fall_distance=0.4")
  p.add_argument("--out", default="runs/uhc", help="run directory")
  start = p.add_mutually_exclusive_group()
  start.add_argument("--resume", metavar="DIR",
                     help="continue from the newest checkpoint in DIR")
  start.add_argument("--init", metavar="DIR",
                     help="start a fresh run (iteration 0; optimiser, "
                     "sampler and RNG from this config) from the policy / "
                     "value params and observation normaliser of the newest "
                     "checkpoint in DIR, or from a shipped controller "
                     "(`egokin export uhc`, e.g. assets/uhc: its policy "
                     "and normaliser, a fresh value network)")
  p.set_defaults(func=_train)
