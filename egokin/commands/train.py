"""`egokin train ...`: training runs, one subcommand per stage.

    egokin train features ...   (egokin.commands.features)
    egokin train uhc ...        (egokin.commands.train_uhc, when written)
    egokin train kinpoly ...    (egokin.commands.train_kinpoly, when written)

`register` adds `train` and calls, for each (module, function) of
`TRAIN_HOOKS` whose module exists, `function(train_subparsers)`.
"""

from __future__ import annotations

import argparse
from egokin.commands import call_hooks

# (module, function) pairs adding `train` subcommands: fn(train_subparsers).
TRAIN_HOOKS = (
    ("egokin.commands.features", "add_train_features_parser"),
    ("egokin.commands.train_uhc", "add_parser"),
    ("egokin.commands.train_kinpoly", "add_parser"),
    ("egokin.commands.train_posereg", "add_parser"),
    ("egokin.commands.train_egopose", "add_parser"),
)


def register(subparsers) -> argparse._SubParsersAction:
  """Adds `train` to the `egokin` parser; returns its subparsers object."""
  p = subparsers.add_parser("train", help="train a stage (features, ...)")
  sub = p.add_subparsers(dest="train_command", metavar="STAGE")
  sub.required = True
  call_hooks(TRAIN_HOOKS, sub)
  return sub
