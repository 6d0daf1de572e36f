"""Where a benchmark's time goes: a `jax.profiler` trace, summarised.

`trace(dir)` records a Perfetto trace (`jax.profiler.trace(...,
create_perfetto_trace=True)`); `summarize(dir)` reads the newest
`perfetto_trace.json.gz` under it and totals the duration of its complete
("X") events per process (`/host:CPU`, `/device:GPU:0`, ...) and per event
name, so two trainers' iterations can be compared from a small JSON
without the profiler's viewer (the raw trace stays in `dir`).
"""

from __future__ import annotations

import collections
import contextlib
import glob
import gzip
import json
import os


def _options():
  """Without the Python tracer: its events (every Python call, the
  profiler's own stop among them) would outweigh the XLA ones."""
  import jax
  options = jax.profiler.ProfileOptions()
  options.python_tracer_level = 0
  return options


def start(log_dir: str) -> None:
  """Starts a trace into `log_dir` (`jax.profiler.start_trace`, with a
  Perfetto JSON trace, without the Python tracer); `stop()` ends it. For a
  callback, where a `with trace(...)` block cannot hold it."""
  import jax
  jax.profiler.start_trace(log_dir, create_perfetto_trace=True,
                           profiler_options=_options())


def stop() -> None:
  """Ends the trace `start` began (and writes it)."""
  import jax
  jax.profiler.stop_trace()


@contextlib.contextmanager
def trace(log_dir: str):
  """`start(log_dir)` ... `stop()` around a `with` block."""
  start(log_dir)
  try:
    yield
  finally:
    stop()


def latest_trace(log_dir: str) -> str:
  """The newest `perfetto_trace.json.gz` under `log_dir`
  (FileNotFoundError naming the folder if there is none)."""
  found = glob.glob(os.path.join(log_dir, "**", "perfetto_trace.json.gz"),
                    recursive=True)
  if not found:
    raise FileNotFoundError(f"{log_dir}: no perfetto_trace.json.gz under it "
                            "(was it written by bench.profile.trace?)")
  return max(found, key=os.path.getmtime)


def summarize_events(events: list, top: int = 25) -> dict:
  """{process name: {"total_ms", "events", "top": [{"name", "ms", "count"}]}}
  from Chrome / Perfetto trace events: the complete ("X") events' `dur`
  (microseconds) summed per process and per name, the `top` names by time
  first. Processes are named by their "process_name" metadata events, else
  "pid N". Host events nest (a caller's span holds its callees'), so a
  host process's total counts time more than once; a GPU stream's kernels
  do not overlap."""
  names = {e["pid"]: e["args"]["name"] for e in events
           if e.get("ph") == "M" and e.get("name") == "process_name"}
  per = collections.defaultdict(lambda: collections.defaultdict(
      lambda: [0.0, 0]))
  for e in events:
    if e.get("ph") != "X":
      continue
    cell = per[names.get(e.get("pid"), f"pid {e.get('pid')}")][e["name"]]
    cell[0] += float(e.get("dur", 0.0))
    cell[1] += 1
  out = {}
  for proc, by_name in sorted(per.items()):
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][0])
    out[proc] = {
        "total_ms": sum(v[0] for v in by_name.values()) / 1e3,
        "events": sum(v[1] for v in by_name.values()),
        "top": [{"name": n, "ms": v[0] / 1e3, "count": v[1]}
                for n, v in ranked[:top]]}
  return out


def summarize(log_dir: str, top: int = 25) -> dict:
  """`summarize_events` of the newest trace under `log_dir`, with its path."""
  path = latest_trace(log_dir)
  with gzip.open(path, "rt") as f:
    data = json.load(f)
  events = data["traceEvents"] if isinstance(data, dict) else data
  return {"trace": path, "processes": summarize_events(events, top)}
