"""`egokin report`: every method on every split, into tables, plots, videos.

    results = run_report("out/report", [load_source("data/d40")],
                         ReportConfig(methods=("ground-truth", "uhc-replay")))

For each dataset and split, each available method (`egokin.report.methods`)
predicts every take; `egokin.evaluation.evaluate_take` scores it and
`summarize` averages. Written to the output folder:

    results.json   per dataset / split / method: the summary, every take's
                   row, and the checkpoints the numbers came from
    report.md      Table 1 (main methods), Table 2 (ablations), per-class
                   success, the paper's Table 1 claims checked on these
                   numbers (`report.claims`, when kinpoly-dyna ran) and
                   its Table 2 claims (when an ablation ran), the
                   skipped methods and why, links to the files
    report.html    the same, self-contained (relative links)
    plots/         success_<dataset>_<split>.png, curves_<run>.png
    videos/        <dataset>_<split>_<method>_<take>.mp4 (+ .png frames)

A method whose checkpoint is missing is skipped and listed with the reason; a
take on which a method fails is recorded with its error and left out of the
means (the report says how many).
"""

from __future__ import annotations

import dataclasses
import datetime
import html
import os
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import tqdm

import egokin
from egokin import dataset as dataset_lib
from egokin import evaluation
from egokin.io import atomic_write_json, atomic_write_text
from egokin.observe.render import safe_filename
from egokin.report import methods as methods_lib
from egokin.report import page as page_lib
from egokin.report import claims, plots, tables, videos

SPLITS = ("train", "test")


@dataclasses.dataclass(frozen=True)
class ReportConfig:
  """What `run_report` runs and renders.

  Attributes:
    methods: method names (None: every registered one).
    splits: the splits of each dataset to evaluate.
    limit: at most this many takes per split (None: all).
    videos: side-by-side videos per dataset, split and method (0: none).
    video_size: panel size, pixels.
    video_frames: at most this many frames per video (None: the whole take).
    video_backend: "auto" | "mujoco" | "skeleton" (`report.videos`).
    uhc: the UHC (a `save_uhc` folder or a `egokin train uhc` run) that
      every method tracking with one uses (uhc-replay, sl+uhc, the closed
      loops); None: the shipped assets/uhc. A method's own `--checkpoint`
      still wins for uhc-replay.
    repeats: runs of each repeatable method (the closed loops) per take:
      run 0 as always (the tables' numbers), runs 1.. from its first state
      perturbed by `perturb` rad per joint (`methods.perturbed_start`); the
      report adds S_inter's mean and spread over the runs. The closed loop
      is chaotic on the sit takes (docs/KINPOLY.md), so one run's S_inter
      is one draw.
    perturb: that perturbation, radians.
  """

  methods: tuple[str, ...] | None = None
  splits: tuple[str, ...] = ("test",)
  limit: int | None = None
  videos: int = 1
  video_size: int = 128
  video_frames: int | None = 300
  video_backend: str = "auto"
  uhc: str | None = None
  repeats: int = 1
  perturb: float = 1e-6

  def __post_init__(self):
    for s in self.splits:
      if s not in SPLITS:
        raise ValueError(f"ReportConfig.splits: unknown split {s!r}, "
                         f"expected {SPLITS}")
    if self.limit is not None and self.limit < 1:
      raise ValueError(f"ReportConfig.limit must be >= 1, got {self.limit}")
    if self.videos < 0 or self.video_size < 8:
      raise ValueError("ReportConfig: videos must be >= 0 and video_size "
                       ">= 8")
    if self.repeats < 1 or not self.perturb >= 0.0:
      raise ValueError(f"ReportConfig: repeats must be >= 1 and perturb "
                       f">= 0, got {self.repeats}, {self.perturb}")
    if self.video_backend not in videos.BACKENDS:
      raise ValueError(f"ReportConfig.video_backend must be one of "
                       f"{videos.BACKENDS}, got {self.video_backend!r}")


@dataclasses.dataclass(frozen=True)
class Source:
  """A dataset to evaluate on."""

  label: str
  data: Any  # egokin.motion.AuthorsDataset
  manifest: dataset_lib.Manifest


def load_source(spec: str, label: str | None = None) -> Source:
  """A dataset as a report source.

  Args:
    spec: a dataset directory (`egokin synth dataset`), or an authors'
      pickle with its split file and features:
      "PKL[,meta=META][,features=FEATURES]".
    label: its name in the report (default: the file / folder name).
  """
  path, _ = dataset_lib.parse_data_spec(spec)
  data, manifest = dataset_lib.load_dataset(spec)
  name = label or os.path.splitext(os.path.basename(os.path.normpath(path)))[0]
  return Source(safe_filename(name), data, manifest)


def resolve_methods(names: Sequence[str] | None,
                    checkpoints: Mapping[str, str], uhc: str | None = None
                    ) -> tuple[list[methods_lib.Method], dict[str, dict]]:
  """The methods that can run, and a status record of every requested one
  (`uhc`: the controller of the methods that track with one).

  Raises:
    KeyError: an unknown method name (also in `checkpoints`).
  """
  known = methods_lib.registered_methods()
  names = list(known if names is None else names)
  for n in list(names) + list(checkpoints):
    if n not in known:
      raise KeyError(f"unknown method {n!r}; registered: {', '.join(known)}")
  ready, status = [], {}
  for n in names:
    try:
      m = methods_lib.make_method(n, checkpoints.get(n), uhc=uhc)
    except Exception as e:  # noqa: BLE001 - a broken method must not stop it
      why = (str(e) if isinstance(e, methods_lib.MethodUnavailable)
             else f"its factory failed: {type(e).__name__}: {e}")
      print(f"egokin report: skipping {n}: {why}", file=sys.stderr)
      status[n] = {"status": "skipped", "reason": why,
                   "checkpoints": [checkpoints[n]] if n in checkpoints else []}
      continue
    ready.append(m)
    status[n] = {"status": "ok", "checkpoints": list(m.checkpoints),
                 "table": m.table, "simulated": m.simulated,
                 "description": m.description}
  return ready, status


def _inputs(src: Source, name: str, split: str, run: int = 0,
            perturb: float = 0.0) -> methods_lib.TakeInputs:
  take = src.data.takes[name]
  files = src.manifest.takes.get(name)
  feats = take.get("of_features")
  return methods_lib.TakeInputs(
      name=name, take=take,
      features=None if feats is None else np.asarray(feats),
      video=None if files is None else files.video,
      camera=None if files is None else files.camera,
      flow=None if files is None else files.flow, split=split,
      dataset=src.manifest.root, run=run, perturb=perturb)


def evaluate_method(method: methods_lib.Method, src: Source, split: str,
                    names: Sequence[str], keep: int = 0, run: int = 0,
                    perturb: float = 0.0
                    ) -> tuple[list[dict], list[tuple[str, dict]]]:
  """Rows of every take, and the predictions of the first `keep` takes
  (`run`, `perturb`: see `TakeInputs`)."""
  rows, kept = [], []
  desc = f"{method.name} {src.label}/{split}" + (f" run {run}" if run else "")
  for name in tqdm.tqdm(names, desc=desc,
                        unit="take", disable=not sys.stderr.isatty()):
    inputs = _inputs(src, name, split, run, perturb)
    try:
      pred = methods_lib.check_prediction(method.name, inputs,
                                          method.predict(inputs))
      row = evaluation.evaluate_take(
          pred["qpos"], inputs.take, pred["obj_pose"], fell=pred["fell"],
          resets=pred["resets"], name=f"{src.label}/{name}")
    except Exception as e:  # noqa: BLE001 - one take must not stop a report
      print(f"egokin report: {method.name} failed on {src.label}/{name}: "
            f"{type(e).__name__}: {e}", file=sys.stderr)
      rows.append({"take": name, "error": f"{type(e).__name__}: {e}"})
      continue
    rows.append({"take": name, **row})
    if len(kept) < keep:
      kept.append((name, pred))
  return rows, kept


def _video(out_dir: str, cfg: ReportConfig, src: Source, split: str,
           method: str, name: str, pred: dict) -> dict:
  take = src.data.takes[name]
  gt = evaluation.ground_truth(take, name)
  files = src.manifest.takes.get(name)
  path = os.path.join(out_dir, "videos", safe_filename(
      f"{src.label}_{split}_{method}_{name}") + ".mp4")
  rec = videos.side_by_side_video(
      path, pred["qpos"], gt.qpos, obj=gt.object,
      pred_obj_pose=pred["obj_pose"], gt_obj_pose=gt.obj_pose,
      ego_video=None if files is None else files.video, size=cfg.video_size,
      max_frames=cfg.video_frames, backend=cfg.video_backend)
  return {"take": name, **dataclasses.asdict(rec)}


def _curves(out_dir: str, runs: Sequence[str]) -> list[dict]:
  out = []
  for run in runs:
    png = os.path.join(out_dir, "plots", "curves_" + safe_filename(
        os.path.basename(os.path.normpath(run))) + ".png")
    try:
      out.append({"run": run, "png": plots.training_curves(run, png)})
    except (FileNotFoundError, ValueError, plots.PlotUnavailable) as e:
      print(f"egokin report: no training curves for {run}: {e}",
            file=sys.stderr)
  return out


def run_report(out_dir: str, sources: Sequence[Source],
               config: ReportConfig = ReportConfig(),
               checkpoints: Mapping[str, str] | None = None,
               runs: Sequence[str] = ()) -> dict[str, Any]:
  """Runs the methods and writes the report (see the module docstring).

  Args:
    out_dir: output folder (created).
    sources: datasets (`load_source`).
    config: `ReportConfig`.
    checkpoints: method name -> checkpoint path, overriding its default.
    runs: run directories whose metrics.jsonl to plot (the methods'
      checkpoint folders that have one are plotted too).

  Returns:
    The results.json content.
  """
  checkpoints = dict(checkpoints or {})
  os.makedirs(out_dir, exist_ok=True)
  ready, status = resolve_methods(config.methods, checkpoints, config.uhc)
  results, notes = [], []
  for src in sources:
    for split in config.splits:
      names = list(src.data.split(split))[:config.limit]
      if not names:
        notes.append(f"{src.label}/{split}: no takes")
        continue
      entry = {"dataset": src.label, "root": src.manifest.root,
               "split": split, "takes": names, "methods": {}}
      first = {}  # Method.same_as -> the name of the method that ran
      for m in ready:
        if m.same_as is not None and m.same_as in first:
          ran = entry["methods"][first[m.same_as]]
          entry["methods"][m.name] = {**ran, "same_as": first[m.same_as],
                                      "checkpoints": list(m.checkpoints),
                                      "videos": []}
          continue
        if m.same_as is not None:
          first[m.same_as] = m.name
        rows, kept = evaluate_method(m, src, split, names, config.videos)
        good = [r for r in rows if "error" not in r]
        vids = [_video(out_dir, config, src, split, m.name, n, p)
                for n, p in kept]
        entry["methods"][m.name] = {
            "checkpoints": list(m.checkpoints), "summary":
            evaluation.summarize(good), "errors": len(rows) - len(good),
            "rows": rows, "videos": vids}
        if m.repeatable and config.repeats > 1:
          entry["methods"][m.name]["repeats"] = _repeats(
              m, src, split, names, config, good)
      summaries = {n: r["summary"] for n, r in entry["methods"].items()}
      sims = {n: status[n]["simulated"] for n in entry["methods"]}
      if claims.OURS in entry["methods"]:
        entry["claims"] = claims.check_claims(summaries, sims)
      if any(status[n]["table"] == "ablation" for n in entry["methods"]):
        entry["ablation_claims"] = claims.check_claims(
            summaries, sims, claims.ABLATION_CLAIMS)
      entry["plot"] = _success_plot(out_dir, entry, status)
      results.append(entry)
  auto = [c for m in ready for c in m.checkpoints
          if os.path.isfile(os.path.join(c, "metrics.jsonl"))]
  payload = {
      "egokin_version": egokin.__version__,
      "created": datetime.datetime.now(datetime.timezone.utc).isoformat(
          timespec="seconds"),
      "config": dataclasses.asdict(config), "methods": status,
      "results": results, "curves": _curves(out_dir, list(runs) + auto),
      "notes": notes}
  atomic_write_json(os.path.join(out_dir, "results.json"), payload)
  atomic_write_text(os.path.join(out_dir, "report.md"),
                    markdown(payload, out_dir))
  html_page(payload, out_dir).write(os.path.join(out_dir, "report.html"))
  return payload


def _repeats(method, src: Source, split: str, names, config: ReportConfig,
             first: list[dict]) -> dict[str, Any]:
  """S_inter (overall and per class) of each of `config.repeats` runs (run
  0: `first`, the table's rows), their mean and standard deviation."""
  summaries = [evaluation.summarize(first)]
  for run in range(1, config.repeats):
    rows, _ = evaluate_method(method, src, split, names, 0, run,
                              config.perturb)
    summaries.append(evaluation.summarize(
        [r for r in rows if "error" not in r]))
  return repeat_stats(summaries, config.perturb)


def repeat_stats(summaries: Sequence[Mapping[str, Any]],
                 perturb: float) -> dict[str, Any]:
  """{"runs", "perturb", "success_rate": [per run], "success_mean",
  "success_std" (population std over the runs; None where no run has a
  value), "falls": [per run], "per_class": {class: {"mean", "std"}}}."""
  def stats(values):
    v = [x for x in values if x is not None]
    if not v:
      return None, None
    return float(np.mean(v)), float(np.std(v))

  rates = [s["success_rate"] for s in summaries]
  mean, std = stats(rates)
  per_class = {}
  for cls in {c for s in summaries for c in s["per_class"]}:
    m, sd = stats([s["per_class"].get(cls, {}).get("success_rate")
                   for s in summaries])
    per_class[cls] = {"mean": m, "std": sd}
  return {"runs": len(summaries), "perturb": perturb, "success_rate": rates,
          "success_mean": mean, "success_std": std,
          "falls": [s["falls"] for s in summaries], "per_class": per_class}


def _success_plot(out_dir: str, entry: dict, status: dict) -> str | None:
  per = {n: r["summary"] for n, r in entry["methods"].items()
         if status[n].get("simulated")}
  if not per or not any(s["per_class"] for s in per.values()):
    return None
  png = os.path.join(out_dir, "plots", safe_filename(
      f"success_{entry['dataset']}_{entry['split']}") + ".png")
  try:
    return plots.success_bars(per, png, f"S_inter per action, "
                              f"{entry['dataset']} / {entry['split']}")
  except plots.PlotUnavailable as e:
    print(f"egokin report: no plots: {e}", file=sys.stderr)
    return None


# ---------------------------------------------------------------------------
# Rendering.


def entry_tables(entry: dict, status: dict) -> list[tables.Table]:
  """Table 1, Table 2 (if any ablation ran) and per-class success."""
  where = f"{entry['dataset']} / {entry['split']} ({len(entry['takes'])} takes)"
  rows = {"main": [], "ablation": []}
  for name, res in entry["methods"].items():
    st = status[name]
    rows[st["table"]].append(tables.TableRow(name, res["summary"],
                                             st["simulated"]))
  out = [tables.results_table(
      rows["main"], f"Table 1: {where}",
      "S_inter: success over the takes (one without an interaction: no "
      "fall, no reset); '-': not simulated or not measurable. E_root / E_cam unitless; FS, PT in mm.")]
  if rows["ablation"]:
    out.append(tables.results_table(rows["ablation"],
                                     f"Table 2 (ablations): {where}"))
  out.append(tables.per_class_table(rows["main"] + rows["ablation"],
                                    f"S_inter per action: {where}"))
  reps = {n: r["repeats"] for n, r in entry["methods"].items()
          if r.get("repeats")}
  if reps:
    out.append(tables.repeats_table(
        reps, f"S_inter over repeated runs: {where}"))
  if entry.get("claims"):
    out.append(claims.claims_table(entry["claims"],
                                   f"The paper's claims: {where}"))
  if entry.get("ablation_claims"):
    out.append(claims.claims_table(
        entry["ablation_claims"], f"The paper's ablation claims: {where}",
        "Table 2"))
  return out


def _rel(path: str, out_dir: str) -> str:
  return os.path.relpath(path, out_dir).replace(os.sep, "/")


def _method_lines(status: dict) -> list[str]:
  lines = []
  for name, st in status.items():
    if st["status"] == "ok":
      ck = ", ".join(st["checkpoints"]) or "no checkpoint"
      desc = f"{st['description']} " if st["description"] else ""
      lines.append(f"{name}: {desc}({ck})")
    else:
      lines.append(f"{name}: SKIPPED, {st['reason']}")
  return lines


def markdown(payload: dict, out_dir: str) -> str:
  """report.md of a results payload."""
  out = ["# egokin report", "",
         f"egokin {payload['egokin_version']}, {payload['created']}.", "",
         "## Methods", ""]
  out += [f"- {line}" for line in _method_lines(payload["methods"])]
  for entry in payload["results"]:
    out += ["", f"## {entry['dataset']} / {entry['split']}", ""]
    for t in entry_tables(entry, payload["methods"]):
      out += [tables.to_markdown(t)]
    if entry.get("plot"):
      out += [f"![success per action]({_rel(entry['plot'], out_dir)})", ""]
    for name, res in entry["methods"].items():
      if res.get("same_as"):
        out += [f"- {name}: the rows of {res['same_as']} (the same policy, "
                "controller and starts; run once)"]
        continue
      if res["errors"]:
        out += [f"- {name}: failed on {res['errors']} takes (see "
                "results.json)"]
      for v in res["videos"]:
        web = (f", [webm]({_rel(v['web'], out_dir)})" if v.get("web")
               else "")
        out += [f"- video, {name}, {v['take']}: [{_rel(v['path'], out_dir)}]"
                f"({_rel(v['path'], out_dir)}) ([frames]"
                f"({_rel(v['sheet'], out_dir)}){web}; {v['backend']})"]
  if payload["curves"]:
    out += ["", "## Training curves", ""]
    out += [f"![{c['run']}]({_rel(c['png'], out_dir)})" for c in
            payload["curves"]]
  if payload["notes"]:
    out += ["", "## Notes", ""] + [f"- {n}" for n in payload["notes"]]
  return "\n".join(out) + "\n"


def html_page(payload: dict, out_dir: str) -> page_lib.Page:
  """report.html of a results payload (write it into `out_dir`)."""
  page = page_lib.Page("egokin report")
  page.paragraph(f"egokin {payload['egokin_version']}, {payload['created']}.")
  page.heading("Methods")
  page.html("<ul>" + "".join(f"<li>{html.escape(line)}</li>"
                             for line in _method_lines(payload["methods"]))
            + "</ul>")
  for entry in payload["results"]:
    page.heading(f"{entry['dataset']} / {entry['split']}")
    for t in entry_tables(entry, payload["methods"]):
      page.html(tables.to_html(t))
    if entry.get("plot"):
      page.image(entry["plot"], "success per action")
    for name, res in entry["methods"].items():
      for v in res["videos"]:
        page.video(v["path"], f"{name}, {v['take']}: input | estimate | "
                   f"ground truth ({v['backend']})", poster=v["sheet"],
                   web=v.get("web"))
  if payload["curves"]:
    page.heading("Training curves")
    for c in payload["curves"]:
      page.image(c["png"], c["run"])
  if payload["notes"]:
    page.heading("Notes")
    for n in payload["notes"]:
      page.paragraph(n)
  page.link(os.path.join(out_dir, "results.json"),
            "results.json (every number, per take, with its checkpoint)")
  return page
