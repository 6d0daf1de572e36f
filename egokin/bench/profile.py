"""Where a benchmark's time goes: a `jax.profiler` trace, summarised.

`trace(dir)` records a Perfetto trace (`jax.profiler.trace(...,
create_perfetto_trace=True)`); `summarize(dir)` reads the newest
`perfetto_trace.json.gz` under it and totals the duration of its complete
("X") events per process (`/host:CPU`, `/device:GPU:0`, ...) and per event
name, with each process's span, busy and idle time and its kernels' time
by group (MuJoCo Warp, copies, XLA), so two trainers' iterations can be
compared from a small JSON without the profiler's viewer (the raw trace
stays in `dir`).
"""

from __future__ import annotations

import collections
import contextlib
import glob
import gzip
import json
import math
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


def kernel_group(name: str) -> str:
  """'warp' for a MuJoCo Warp kernel (`..._cuda_kernel_forward`), 'memory'
  for a copy or fill (Memcpy*, memcpy*, Memset*, memset*), else 'xla'."""
  if name.endswith("_cuda_kernel_forward"):
    return "warp"
  if name.lower().startswith(("memcpy", "memset")):
    return "memory"
  return "xla"


def _sweep(spans: list) -> tuple:
  """One pass over (start, end, name) microsecond spans in start order:
  (the time covered by their union, each instant once; {(after, before):
  [gap time, count]}, each gap between busy stretches keyed by the event
  that ended last before it and the one that ended it)."""
  busy, gaps = 0.0, collections.defaultdict(lambda: [0.0, 0])
  end, last = -math.inf, None
  for a, b, name in sorted(spans):
    if b <= end:  # inside the current busy stretch
      continue
    if a > end and last is not None:
      cell = gaps[(last, name)]
      cell[0] += a - end
      cell[1] += 1
    busy += b - max(a, end)
    end, last = b, name
  return busy, gaps


def _ranked_gaps(gaps: dict, top: int) -> list:
  ranked = sorted(gaps.items(), key=lambda kv: -kv[1][0])
  return [{"after": k[0], "before": k[1], "ms": v[0] / 1e3, "count": v[1]}
          for k, v in ranked[:top]]


def busy_ms(spans: list) -> float:
  """Milliseconds covered by the union of (start, end) microsecond spans,
  so overlapping or nested events count once."""
  return _sweep([(a, b, "") for a, b in spans])[0] / 1e3


def idle_gaps(spans: list, top: int = 10) -> list:
  """Where a process sat idle: the gaps between its events, grouped by the
  event that ended last before the gap ("after") and the one that ended
  it ("before"), the `top` groups by total time first, as [{"after",
  "before", "ms", "count"}]. `spans`: (start, end, name) in microseconds;
  overlapping or nested events count as one busy stretch, so the gaps'
  total is span - busy (`summarize_events`' idle_ms)."""
  return _ranked_gaps(_sweep(spans)[1], top)


def load_events(path: str) -> list:
  """The events of a gzipped Chrome / Perfetto JSON trace (either a bare
  list or an object with "traceEvents")."""
  with gzip.open(path, "rt") as f:
    data = json.load(f)
  return data["traceEvents"] if isinstance(data, dict) else data


def process_names(events: list) -> dict:
  """{pid: name} from a trace's "process_name" metadata events."""
  return {e["pid"]: e["args"]["name"] for e in events
          if e.get("ph") == "M" and e.get("name") == "process_name"}


def gpu_process(names: dict, where: str = "trace"):
  """The first key of `names` ({key: process name}) whose name holds
  "GPU"; else a ValueError naming `where` and the processes it has."""
  for k, name in names.items():
    if "GPU" in name:
      return k
  raise ValueError(f"{where}: no GPU process (processes "
                   f"{sorted(names.values())})")


def summarize_events(events: list, top: int = 25) -> dict:
  """{process name: {"total_ms", "events", "span_ms", "busy_ms",
  "idle_ms", "groups", "top": [{"name", "ms", "count"}]}} from Chrome /
  Perfetto trace events: the complete ("X") events' `dur` (microseconds)
  summed per process and per name, the `top` names by time first.
  Processes are named by their "process_name" metadata events, else
  "pid N". Host events nest (a caller's span holds its callees'), so a
  host process's total counts time more than once. `span_ms` runs from the
  process's first event's start (`ts`) to its last one's end; `busy_ms` is
  the time some event of it ran (the union of its events, each instant
  once); `idle_ms` = span_ms - busy_ms: on a GPU, the time within the
  traced work when no kernel or copy ran; `gaps`: where that time fell
  (`idle_gaps`, the 10 largest groups). `groups`: total_ms by
  `kernel_group` of the event names (warp / memory / xla)."""
  names = process_names(events)
  per = collections.defaultdict(lambda: collections.defaultdict(
      lambda: [0.0, 0]))
  spans = collections.defaultdict(list)
  for e in events:
    if e.get("ph") != "X":
      continue
    proc = names.get(e.get("pid"), f"pid {e.get('pid')}")
    cell = per[proc][e["name"]]
    dur = float(e.get("dur", 0.0))
    cell[0] += dur
    cell[1] += 1
    if "ts" in e:
      spans[proc].append((float(e["ts"]), float(e["ts"]) + dur, e["name"]))
  out = {}
  for proc, by_name in sorted(per.items()):
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][0])
    groups = collections.defaultdict(float)
    for n, v in by_name.items():
      groups[kernel_group(n)] += v[0] / 1e3
    s = spans[proc]
    span = (max(b for _, b, _ in s) - min(a for a, _, _ in s)) / 1e3 if s \
        else 0.0
    busy_us, gaps = _sweep(s)  # one pass gives both
    busy = busy_us / 1e3
    out[proc] = {
        "total_ms": sum(v[0] for v in by_name.values()) / 1e3,
        "events": sum(v[1] for v in by_name.values()),
        "span_ms": span, "busy_ms": busy, "idle_ms": span - busy,
        "gaps": _ranked_gaps(gaps, 10),
        "groups": dict(sorted(groups.items())),
        "top": [{"name": n, "ms": v[0] / 1e3, "count": v[1]}
                for n, v in ranked[:top]]}
  return out


def summarize(log_dir: str, top: int = 25) -> dict:
  """`summarize_events` of the newest trace under `log_dir`, with its path."""
  path = latest_trace(log_dir)
  return {"trace": path,
          "processes": summarize_events(load_events(path), top)}


# MuJoCo Warp's solver loop in a trace: each physics step launches one
# `_kinematics_branch` kernel; the solver's CUDA graph while node is
# entered by a fill of its condition (`memtile_value_kernel`) and the
# node's `set_conditional_if_handle_kernel`, which runs again after each
# pass's `_solve_done`.
STEP_KERNEL = "_kinematics_branch"
ENTRY_KERNEL = "void memtile_value_kernel"
CONDITIONAL_KERNEL = "set_conditional_if_handle_kernel"


def solver_loops(events: list, period: int = 15) -> dict:
  """How the GPU ran MuJoCo Warp's solver loop in one trace's events.

  On the GPU process (the one whose name holds "GPU"), in start order:
  `steps`, the physics steps (`STEP_KERNEL` launches); `entries`, the
  loop entries (a `CONDITIONAL_KERNEL` right after an `ENTRY_KERNEL`);
  `passes_per_step`, the conditional's other launches (one after each
  recorded pass) per step; `entry_gap_us`, the GPU's idle time from an
  entry's conditional to the next event ({"median", "mean", "over_200"}:
  how many exceed 200 us), also averaged by step index modulo `period`
  (the substeps of a policy step: `entry_gap_by_substep_us`); and
  `body_streams`, the thread (stream) names of the event after each
  entry, with counts; `same_launch`, the entries whose next event has the
  conditional's `correlation_id` (the same host launch, so any wait
  between them is inside one CUDA graph's execution)."""
  names = process_names(events)
  threads = {(e["pid"], e["tid"]): e["args"]["name"] for e in events
             if e.get("ph") == "M" and e.get("name") == "thread_name"}
  gpu = gpu_process(names, "solver_loops")
  xs = sorted((e for e in events if e.get("ph") == "X"
               and e.get("pid") == gpu and "ts" in e),
              key=lambda e: float(e["ts"]))
  steps, passes, gaps, streams = -1, 0, [], collections.Counter()
  same = 0
  end = -math.inf
  for i, e in enumerate(xs):
    ts = float(e["ts"])
    if e["name"].startswith(STEP_KERNEL):
      steps += 1
    prev = xs[i - 1]["name"] if i else ""
    if prev.startswith(CONDITIONAL_KERNEL):
      if i >= 2 and xs[i - 2]["name"].startswith(ENTRY_KERNEL):
        gaps.append((max(steps, 0), max(0.0, ts - end)))
        streams[threads.get((e["pid"], e["tid"]), str(e["tid"]))] += 1
        corr = e.get("args", {}).get("correlation_id")
        same += corr is not None and corr == xs[i - 1].get(
            "args", {}).get("correlation_id")
      else:
        passes += 1
    end = max(end, ts + float(e.get("dur", 0.0)))
  steps += 1
  g = sorted(v for _, v in gaps)
  by = [[v for s, v in gaps if s % period == k] for k in range(period)]
  return {
      "steps": steps, "entries": len(gaps),
      "passes_per_step": passes / steps if steps else 0.0,
      "entry_gap_us": {
          "median": g[len(g) // 2] if g else 0.0,
          "mean": sum(g) / len(g) if g else 0.0,
          "over_200": sum(v > 200.0 for v in g)},
      "entry_gap_by_substep_us": [sum(v) / len(v) if v else 0.0
                                  for v in by],
      "body_streams": dict(streams.most_common()), "same_launch": same}
