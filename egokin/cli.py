"""The `egokin` console command.

Each subcommand lives in its own module under `egokin.commands` and exposes
`register(subparsers)`, which adds its parser and sets `func` on it; the
modules import their heavy dependencies inside the command functions, so
`egokin --help` stays fast.
"""

from __future__ import annotations

import argparse
import sys

from egokin.commands import call_hooks

# Subcommand modules, in the order `egokin --help` lists them.
_COMMAND_MODULES = (
    "egokin.commands.model",
    "egokin.commands.bench",
    "egokin.commands.metrics",
    "egokin.commands.data",
    "egokin.commands.synth",
    "egokin.commands.train",
    "egokin.commands.sweep",
    "egokin.commands.features",
    "egokin.commands.eval",
    "egokin.commands.curve",
    "egokin.commands.estimate",
    "egokin.commands.export",
    "egokin.commands.report",
    "egokin.commands.demo",
)


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="egokin",
      description="Physics-based egocentric pose estimation (Kin_poly) on JAX / MJX.",
  )
  subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
  subparsers.required = True
  call_hooks([(m, "register") for m in _COMMAND_MODULES], subparsers)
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
