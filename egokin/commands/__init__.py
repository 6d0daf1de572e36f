"""Subcommands of the `egokin` console command (see `egokin.cli`)."""

from __future__ import annotations

import importlib


def call_hooks(hooks, subparsers) -> None:
  """Calls `fn(subparsers)` for each (module, fn) of `hooks`.

  A module that does not exist (a stage not written yet) is skipped; any
  other import error propagates.
  """
  for name, fn in hooks:
    try:
      module = importlib.import_module(name)
    except ModuleNotFoundError as e:
      if e.name == name:
        continue
      raise
    getattr(module, fn)(subparsers)
