"""The paper's Table 1 and Table 2 claims checked on hand-made summaries."""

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


def test_ablation_verdicts_by_hand():
  ablations = {
      "kinpoly-dyna": _summary(success_rate=0.5, cam_error=0.4,
                               foot_skating=2.0, penetration=3.0),
      "sl+uhc": _summary(success_rate=0.25, cam_error=0.6, foot_skating=1.0,
                         penetration=5.0),
      "dyna-sl-only": _summary(success_rate=0.5, cam_error=0.3,
                               foot_skating=4.0, penetration=1.0)}
  sims = {n: True for n in ablations}
  got = {c["claim"]: c for c in claims.check_claims(
      ablations, sims, claims.ABLATION_CLAIMS)}
  assert len(got) == len(claims.ABLATION_CLAIMS) == 13
  # dyna-full did not run: kinpoly-dyna (its default run) stands for it.
  s = got["kinpoly-dyna has a higher S_inter than sl+uhc"]
  assert s["holds"] is True and s["here"] == "50.0% vs 25.0%"
  assert s["paper"] == "92.3% vs 73.2%"
  assert got["kinpoly-dyna has a lower E_cam than sl+uhc"]["holds"] is True
  fs = got["kinpoly-dyna has a lower FS than sl+uhc"]
  assert fs["holds"] is False and fs["paper"] == "2.742 vs 4.234 mm"
  tie = got["kinpoly-dyna has a higher S_inter than dyna-sl-only"]
  assert tie["holds"] is False  # equal is not higher
  assert got["kinpoly-dyna has a lower PT than dyna-sl-only"]["holds"] is False
  nocam = got["kinpoly-dyna has a lower E_cam than dyna-no-camera"]
  assert nocam["holds"] is None and "dyna-no-camera did not run" in \
      nocam["verdict"]
  r2 = got["dyna-sl-only has a higher S_inter than sl+uhc"]
  assert r2["holds"] is True and r2["paper"] == "80.9% vs 73.2%"
  # With dyna-full in the summaries, it is the full method.
  with_full = dict(ablations, **{"dyna-full": _summary(success_rate=0.1)})
  full = claims.check_claims(with_full, dict(sims, **{"dyna-full": True}),
                             claims.ABLATION_CLAIMS)[0]
  assert full["claim"] == "dyna-full has a higher S_inter than sl+uhc"
  assert full["holds"] is False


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
  entry["ablation_claims"] = claims.check_claims(
      SUMMARIES, SIMULATED, claims.ABLATION_CLAIMS)
  (table,) = [t for t in runner.entry_tables(entry, status)
              if t.title.startswith("The paper's ablation claims")]
  assert table.header[0] == "Claim (paper, Table 2)"
  assert len(table.rows) == 13
