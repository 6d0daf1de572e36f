"""MuJoCo Warp's solver loop in `egokin bench uhc --profile` traces.

    python experiments/trace_solver.py TRACE.json.gz [...] [--period 15]

For each Perfetto trace (`warp_gpu.sh profile` brings them back as
`trace_{brax,egokin}_16384_CARD.json.gz`), prints
`egokin.bench.profile.solver_loops` as one JSON line: physics steps, the
solver's recorded passes per step, the GPU's idle time after each entry of
its CUDA graph while node (median, mean, how many over 200 us, and the mean
per substep of a policy step), and the streams the loop's first kernel ran
on.
"""
import argparse
import json
import sys

from egokin.bench import profile


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("traces", nargs="+")
  p.add_argument("--period", type=int, default=15,
                 help="physics steps per policy step (default 15)")
  args = p.parse_args(argv)
  for path in args.traces:
    out = profile.solver_loops(profile.load_events(path), args.period)
    out["entry_gap_by_substep_us"] = [
        round(v, 1) for v in out["entry_gap_by_substep_us"]]
    print(json.dumps({"trace": path, **out}))
  return 0


if __name__ == "__main__":
  sys.exit(main())
