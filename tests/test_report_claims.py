"""The paper's Table 1 claims checked on hand-made summaries."""

from egokin.report import claims, runner, tables


def _summary(**kw):
  base = {"success_rate": None, "root_error": None, "mpjpe": None,
          "foot_skating": None, "penetration": None, "takes": 5,
          "per_class": {}}
  return {**base, **kw}


SUMMARIES = {
    "kinpoly-dyna": _summary(success_rate=0.95, root_error=0.3, mpjpe=50.0,
                             foot_skating=2.0, penetration=9.0),
    "kinpoly-sl": _summary(root_error=0.2, mpjpe=40.0, foot_skating=5.0,
                           penetration=3.0),
    "posereg": _summary(root_error=0.9, mpjpe=45.0, foot_skating=8.0,
                        penetration=40.0),
}
SIMULATED = {"kinpoly-dyna": True, "kinpoly-sl": False, "posereg": False}


def test_verdicts_by_hand():
  got = {c["claim"]: c for c in claims.check_claims(SUMMARIES, SIMULATED)}
  assert len(got) == len(claims.CLAIMS) == 9
  s_inter = got["kinpoly-dyna: S_inter >= 90%"]
  assert s_inter["holds"] is True and s_inter["here"] == "95.0%"
  fs = got["kinpoly-dyna has a lower FS than kinpoly-sl"]
  assert fs["holds"] is True and fs["here"] == "2 vs 5"
  pt = got["kinpoly-dyna has a lower PT than kinpoly-sl"]
  assert pt["holds"] is False and pt["verdict"] == "does not reproduce"
  assert got["kinpoly-dyna has a lower E_root than posereg"]["holds"] is True
  mpjpe = got["kinpoly-dyna has a lower E_mpjpe than posereg"]
  assert mpjpe["holds"] is False and mpjpe["here"] == "50 vs 45"
  kin = got["kinpoly-dyna has a higher S_inter than posereg"]
  assert kin["holds"] is None
  assert kin["verdict"] == "not measured (posereg is kinematic: no S_inter)"
  ego = got["kinpoly-dyna has a higher S_inter than egopose"]
  assert ego["holds"] is None and "egopose did not run" in ego["verdict"]


def test_threshold_edge_and_missing_values():
  low = dict(SUMMARIES, **{"kinpoly-dyna": _summary(success_rate=0.899)})
  (first, *_rest) = claims.check_claims(low, SIMULATED)
  assert first["holds"] is False and first["here"] == "89.9%"
  exact = dict(SUMMARIES, **{"kinpoly-dyna": _summary(success_rate=0.9)})
  assert claims.check_claims(exact, SIMULATED)[0]["holds"] is True
  fs = claims.check_claims(low, SIMULATED)[1]
  assert fs["holds"] is None and "kinpoly-dyna has no FS" in fs["verdict"]


def test_report_pages_carry_the_claims():
  entry = {"dataset": "d", "split": "test", "takes": ["a"],
           "methods": {n: {"summary": s} for n, s in SUMMARIES.items()},
           "claims": claims.check_claims(SUMMARIES, SIMULATED)}
  status = {n: {"table": "main", "simulated": SIMULATED[n]}
            for n in SUMMARIES}
  (table,) = [t for t in runner.entry_tables(entry, status)
              if t.title.startswith("The paper's claims")]
  md = tables.to_markdown(table)
  assert ("| kinpoly-dyna has a lower PT than kinpoly-sl | 0.686 vs 10.076 "
          "mm | 9 vs 3 | does not reproduce |") in md
  del entry["claims"]
  assert not [t for t in runner.entry_tables(entry, status)
              if t.title.startswith("The paper's claims")]
