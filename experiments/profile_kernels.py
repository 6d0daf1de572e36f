"""Kernel times per iteration from `egokin bench uhc --profile` rows.

    python experiments/profile_kernels.py ROW.json [ROW.json ...] [--top 30]

Each row's JSON (`results[0].profile`) holds its GPU process's top kernels
over the traced call: one egokin iteration, or one Brax epoch of the row's
`iterations` iterations. This prints one table, a line per kernel name and
a column per row: milliseconds / launches per iteration (a Brax epoch is
divided by its iterations), so two trainers' physics can be compared kernel
by kernel (e.g. the contact kernels, whose work follows the states the
rollouts visit). Rows are ordered by the first row's time.
"""
import argparse
import json
import os
import sys

from egokin.bench import profile


def per_iteration(path: str) -> dict:
  row = json.load(open(path))["results"][0]
  procs = row["profile"]["processes"]
  try:
    gpu = procs[profile.gpu_process({k: k for k in procs},
                                    f"{path}: results[0].profile")]
  except ValueError as e:
    raise SystemExit(str(e)) from None
  div = row["iterations"] if row["trainer"] == "brax" else 1
  return {t["name"]: (t["ms"] / div, t["count"] / div) for t in gpu["top"]}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("rows", nargs="+")
  p.add_argument("--top", type=int, default=30)
  args = p.parse_args(argv)
  tables = [per_iteration(r) for r in args.rows]
  names = sorted(set().union(*tables), key=lambda n: -tables[0].get(
      n, (0.0, 0))[0])[:args.top]
  print("kernel".ljust(42) + "".join(
      os.path.basename(r)[:22].rjust(24) for r in args.rows))
  for n in names:
    cells = "".join(
        (f"{t[n][0]:9.1f} ms /{t[n][1]:6.0f}" if n in t else "-").rjust(24)
        for t in tables)
    print(n[:40].ljust(42) + cells)
  return 0


if __name__ == "__main__":
  sys.exit(main())
