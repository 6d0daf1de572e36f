"""The paper's Table 1 claims, checked on a report's numbers.

`check_claims(summaries)` takes one dataset split's method summaries
(`egokin.evaluation.summarize` results by method name) and returns, for each
claim the paper makes on its MoCap test set (Kin_poly, NeurIPS 2021, Table 1
and Sec. 4.1), whether the numbers here reproduce it:

* the dynamics-regulated policy (kinpoly-dyna) reaches S_inter >= 90%
  (paper: 96.9%);
* it has less foot skating and penetration than the supervised policy
  (kinpoly-sl, kinematic);
* it beats PoseReg and EgoPose on E_root and E_mpjpe, and EgoPose on
  S_inter (PoseReg is kinematic: it has no S_inter, in the paper as here).

`check_claims(summaries, claims=ABLATION_CLAIMS)` checks Table 2's (Sec.
4.2, measured in the paper on its real-world split): the full method
(dyna-full; when it did not run, kinpoly-dyna stands for it, as the
kinpoly-dyna of a full run would) beats each ablation
(sl+uhc, dyna-sl-only, dyna-no-camera) on S_inter, E_cam, FS and PT, and
the supervised part of Alg. 2 alone beats the UHC as post-processing on
S_inter.

Lower is better for every error; a claim whose method did not run, or whose
value is missing, is "not measured" with the reason. `claims_table` renders
them as a `tables.Table` (the report puts one under each split's tables).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from egokin.report import tables

OURS = "kinpoly-dyna"
FULL = "dyna-full"  # Table 2's full method; kinpoly-dyna when it did not run
HOLDS, FAILS = "holds", "does not reproduce"


@dataclasses.dataclass(frozen=True)
class Claim:
  """`ours` beats `other` on `key` (a lower value) or, with `other` None,
  reaches `threshold` on `key`; `paper` quotes the paper's numbers."""

  key: str
  other: str | None
  paper: str
  threshold: float | None = None
  higher_is_better: bool = False
  ours: str = OURS


# (summary key, header) of the metrics the claims use.
NAMES = {"success_rate": "S_inter", "cam_error": "E_cam",
         "foot_skating": "FS",
         "penetration": "PT", "root_error": "E_root", "mpjpe": "E_mpjpe"}

CLAIMS = (
    Claim("success_rate", None, "96.9%", threshold=0.9,
          higher_is_better=True),
    Claim("foot_skating", "kinpoly-sl", "2.474 vs 5.579 mm"),
    Claim("penetration", "kinpoly-sl", "0.686 vs 10.076 mm"),
    Claim("root_error", "posereg", "0.205 vs 0.857"),
    Claim("mpjpe", "posereg", "40.4 vs 87.7 mm"),
    Claim("success_rate", "posereg", "PoseReg is kinematic: -",
          higher_is_better=True),
    Claim("root_error", "egopose", "0.205 vs 1.957"),
    Claim("mpjpe", "egopose", "40.4 vs 139.3 mm"),
    Claim("success_rate", "egopose", "96.9% vs 48.4%", higher_is_better=True),
)

# Table 2 (R1 sl+uhc, R2 dyna-sl-only, R3 dyna-no-camera, R4 full): the
# paper's numbers (S_inter, E_cam, FS, PT) are R1 73.2%, 0.611, 4.234, 1.986;
# R2 80.9%, 0.566, 3.667, 4.490; R3 54.1%, 1.129, 7.070, 5.346; R4 92.3%,
# 0.476, 2.742, 1.229.
_TABLE2 = {"sl+uhc": ("73.2%", "0.611", "4.234", "1.986"),
           "dyna-sl-only": ("80.9%", "0.566", "3.667", "4.490"),
           "dyna-no-camera": ("54.1%", "1.129", "7.070", "5.346")}
_R4 = ("92.3%", "0.476", "2.742", "1.229")
ABLATION_CLAIMS = tuple(
    Claim(key, other, f"{full} vs {theirs}" + (
        " mm" if key in ("foot_skating", "penetration") else ""),
          higher_is_better=key == "success_rate", ours=FULL)
    for other, row in _TABLE2.items()
    for key, full, theirs in zip(
        ("success_rate", "cam_error", "foot_skating", "penetration"), _R4,
        row)) + (
    Claim("success_rate", "sl+uhc", "80.9% vs 73.2%", higher_is_better=True,
          ours="dyna-sl-only"),)


def _text(c: Claim, ours: str) -> str:
  name = NAMES[c.key]
  if c.other is None:
    return f"{ours}: {name} >= {100 * c.threshold:.0f}%"
  word = "higher" if c.higher_is_better else "lower"
  return f"{ours} has a {word} {name} than {c.other}"


def _fmt(key: str, value: float) -> str:
  return f"{100 * value:.1f}%" if key == "success_rate" else f"{value:.3g}"


def _value(summaries, simulated, method: str, key: str):
  """(value, why it is missing)."""
  if method not in summaries:
    return None, f"{method} did not run"
  if key == "success_rate" and not simulated.get(method, True):
    return None, f"{method} is kinematic: no S_inter"
  value = summaries[method].get(key)
  if value is None:
    return None, f"{method} has no {NAMES[key]}"
  return float(value), ""


def check_claims(summaries: Mapping[str, Mapping[str, Any]],
                 simulated: Mapping[str, bool] | None = None,
                 claims: tuple[Claim, ...] = CLAIMS
                 ) -> list[dict[str, Any]]:
  """Each claim as {"claim", "paper", "here", "holds" (True, False or None:
  not measured), "verdict"} for one split's summaries by method name;
  `simulated` says which methods ran in physics (a kinematic one has no
  S_inter); `claims` is Table 1's (CLAIMS) or Table 2's (ABLATION_CLAIMS)."""
  simulated = dict(simulated or {})
  out = []
  for c in claims:
    name = OURS if c.ours == FULL and FULL not in summaries else c.ours
    ours, why = _value(summaries, simulated, name, c.key)
    other, why_other = (None, "") if c.other is None else _value(
        summaries, simulated, c.other, c.key)
    missing = why or why_other
    if missing:
      holds, here = None, "-"
    elif c.other is None:
      holds = ours >= c.threshold
      here = _fmt(c.key, ours)
    else:
      holds = ours > other if c.higher_is_better else ours < other
      here = f"{_fmt(c.key, ours)} vs {_fmt(c.key, other)}"
    verdict = (f"not measured ({missing})" if holds is None
               else HOLDS if holds else FAILS)
    out.append({"claim": _text(c, name), "paper": c.paper, "here": here,
                "holds": holds, "verdict": verdict})
  return out


def claims_table(claims, title: str, table: str = "Table 1"
                 ) -> tables.Table:
  """The claims as a report table: claim | paper | here | verdict."""
  return tables.Table(
      title, (f"Claim (paper, {table})", "paper", "here", "verdict"),
      tuple((c["claim"], c["paper"], c["here"], c["verdict"])
            for c in claims),
      "lower is better for every error; 'here' is this split's numbers")
