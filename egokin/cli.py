"""The `egokin` console command.

Each subcommand lives in its own module under `egokin.commands` and exposes
`register(subparsers)`, which adds its parser and sets `func` on it. Modules
are imported lazily so that `egokin --help` stays fast and a broken optional
dependency only breaks the subcommand that needs it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommand modules, in the order `egokin --help` lists them.
_COMMAND_MODULES = (
    "egokin.commands.model",
    "egokin.commands.bench",
    "egokin.commands.metrics",
    "egokin.commands.data",
    "egokin.commands.synth",
    "egokin.commands.train",
    "egokin.commands.features",
)


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="egokin",
      description="Physics-based egocentric pose estimation (Kin_poly) on JAX / MJX.",
  )
  subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
  subparsers.required = True
  for name in _COMMAND_MODULES:
    try:
      module = importlib.import_module(name)
    except ModuleNotFoundError as e:
      if e.name == name:  # not written yet
        continue
      raise
    module.register(subparsers)
  return parser


def main(argv: list[str] | None = None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  try:
    return int(args.func(args) or 0)
  except (ValueError, FileNotFoundError, FileExistsError, KeyError) as e:
    # Bad input: one clear line, no traceback.
    print(f"egokin {args.command}: error: {e}", file=sys.stderr)
    return 2


if __name__ == "__main__":
  sys.exit(main())
