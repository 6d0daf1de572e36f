"""JSON and `--set key=value` for frozen dataclass configs (generic).

A config is a frozen dataclass whose fields are bool, int, float, str,
tuples of int / float, `X | None` of those, or another such dataclass
(nested: JSON objects, `--set outer.inner=value`).

    d = to_dict(cfg)                      # JSON-ready (tuples -> lists)
    cfg = from_dict(Config, d, "run.json")  # type-checked, unknown keys refused
    cfg = replace_from_strings(cfg, ["batch_size=8", "policy.step_gru=64"])

`JsonConfig` gives a config class `to_dict` / `from_dict` methods.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from egokin import io as eio


def _hints(cls) -> dict[str, Any]:
  hints = typing.get_type_hints(cls)
  return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _optional(tp) -> tuple[Any, bool]:
  """(inner type, True) for `X | None`, else (tp, False)."""
  args = typing.get_args(tp)
  if type(None) in args and len(args) == 2:
    return next(a for a in args if a is not type(None)), True
  return tp, False


def _type_name(tp) -> str:
  inner, opt = _optional(tp)
  if typing.get_origin(inner) is tuple:
    name = f"a list of {typing.get_args(inner)[0].__name__}"
  else:
    name = getattr(inner, "__name__", str(inner))
  return name + (" or null" if opt else "")


def to_dict(cfg) -> dict[str, Any]:
  """A JSON-ready dict of a config (nested configs as dicts)."""
  out = {}
  for f in dataclasses.fields(cfg):
    v = getattr(cfg, f.name)
    if dataclasses.is_dataclass(v):
      v = to_dict(v)
    elif isinstance(v, tuple):
      v = list(v)
    out[f.name] = v
  return out


def _coerce(where: str, value, tp):
  """Checks a JSON value against a field type; lists become tuples."""
  inner, opt = _optional(tp)
  if value is None and opt:
    return None
  if dataclasses.is_dataclass(inner):
    if isinstance(value, inner):
      return value
    if not isinstance(value, Mapping):
      raise ValueError(f"{where}: expected an object of {inner.__name__} "
                       f"fields, got {value!r}")
    return from_dict(inner, value, where)
  is_num = isinstance(value, (int, float)) and not isinstance(value, bool)
  if inner is bool:
    ok = isinstance(value, bool)
  elif inner is int:
    ok = is_num and float(value).is_integer()
    value = int(value) if ok else value
  elif inner is float:
    ok, value = is_num, (float(value) if is_num else value)
  elif inner is str:
    ok = isinstance(value, str)
  elif typing.get_origin(inner) is tuple:
    elem = typing.get_args(inner)[0]
    ok = isinstance(value, (list, tuple))
    if ok:
      value = tuple(_coerce(where, v, elem) for v in value)
  else:
    raise TypeError(f"{where}: unsupported config field type {tp}")
  if not ok:
    raise ValueError(f"{where}: expected {_type_name(tp)}, got {value!r}")
  return value


def from_dict(cls, d: Mapping[str, Any], where: str = "config"):
  """Builds `cls` from a (partial) dict; missing fields keep defaults.

  Raises:
    ValueError: naming `where` and the field, for unknown keys (with close
      matches) or values of the wrong type.
  """
  hints = _hints(cls)
  unknown = sorted(set(d) - set(hints))
  if unknown:
    close = difflib.get_close_matches(unknown[0], list(hints), n=3)
    hint = f" (did you mean {close}?)" if close else ""
    raise ValueError(f"{where}: unknown {cls.__name__} keys {unknown}{hint}; "
                     f"expected some of {sorted(hints)}")
  return cls(**{k: _coerce(f"{where}: {cls.__name__}.{k}", v, hints[k])
                for k, v in d.items()})


class JsonConfig:
  """Mixin for frozen dataclass configs: `to_dict()` and `from_dict(d)`."""

  def to_dict(self) -> dict[str, Any]:
    return to_dict(self)

  @classmethod
  def from_dict(cls, d: Mapping[str, Any], where: str = "config"):
    return from_dict(cls, d, where)


def _parse(where: str, raw: str, tp):
  """Parses a command-line string for a field of type `tp`."""
  inner, opt = _optional(tp)
  if opt and raw.lower() in ("none", "null"):
    return None
  if inner is bool:
    low = raw.lower()
    if low not in ("true", "false", "1", "0", "yes", "no"):
      raise ValueError(f"{where}: expected a bool, got {raw!r}")
    return low in ("true", "1", "yes")
  if inner is str:
    return raw
  try:
    if typing.get_origin(inner) is tuple:
      value = json.loads("[" + raw.strip("[]() ") + "]")
    else:
      value = json.loads(raw)
  except json.JSONDecodeError:
    raise ValueError(f"{where}: expected {_type_name(tp)}, got {raw!r}") \
        from None
  return _coerce(where, value, tp)


def replace_from_strings(cfg, assignments: Iterable[str]):
  """`cfg` with `key=value` overrides; `outer.inner=value` for nested ones.

  Raises:
    ValueError: for a malformed item, an unknown key or a wrong type.
  """
  out = cfg
  for item in assignments:
    key, sep, raw = item.partition("=")
    if not sep:
      raise ValueError(f"--set {item!r}: expected key=value")
    out = _replace_one(out, key.strip().split("."), raw.strip(), item)
  return out


def _replace_one(cfg, path: list[str], raw: str, item: str):
  hints = _hints(type(cfg))
  name = path[0]
  if name not in hints:
    close = difflib.get_close_matches(name, list(hints), n=3)
    hint = f"; did you mean {close}?" if close else ""
    raise ValueError(f"--set {item!r}: unknown {type(cfg).__name__} key "
                     f"{name!r}{hint}")
  current = getattr(cfg, name)
  if dataclasses.is_dataclass(current):
    if len(path) == 1:
      first = dataclasses.fields(current)[0].name
      raise ValueError(f"--set {item!r}: {name!r} is a section; set one of "
                       f"its keys, e.g. {name}.{first}=...")
    value = _replace_one(current, path[1:], raw, item)
  else:
    if len(path) > 1:
      raise ValueError(f"--set {item!r}: {name!r} has no sub-keys")
    value = _parse(f"--set {item!r}", raw, hints[name])
  return dataclasses.replace(cfg, **{name: value})


def read_json_object(path: str | os.PathLike, what: str = "config"
                     ) -> dict[str, Any]:
  """The JSON object in a config file; clear errors for a missing file,
  invalid JSON or a non-object."""
  path = os.fspath(path)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no such config file")
  try:
    with open(path, encoding="utf-8") as f:
      d = json.load(f)
  except json.JSONDecodeError as e:
    raise eio.FileFormatError(f"{path}: not valid JSON ({e})") from e
  if not isinstance(d, dict):
    raise eio.FileFormatError(f"{path}: expected a JSON object of {what} "
                              "fields")
  return d


def load_json(cls, path: str | os.PathLike):
  """Reads a (partial) config of type `cls` from a JSON file."""
  return from_dict(cls, read_json_object(path, cls.__name__),
                   os.fspath(path))


def save_json(path: str | os.PathLike, cfg) -> None:
  """Atomically writes `to_dict(cfg)` as JSON."""
  eio.atomic_write_json(path, to_dict(cfg), sort_keys=True)
