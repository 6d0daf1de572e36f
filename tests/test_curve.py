"""`egokin curve`: window means of a run's metrics.jsonl, hand-computed."""

import json
import math

import pytest

from egokin.cli import main
from egokin.train import curve


def _write(path, rows):
  path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_window_means_by_hand(tmp_path):
  rows = [{"iteration": i, "a": float(i), "s": (math.nan if i == 3 else 1.0)}
          for i in range(1, 7)]
  _write(tmp_path / "metrics.jsonl", rows)
  got = curve.window_means(curve.read_metrics(str(tmp_path)), ["a", "s"], [3, 6], window=3)
  assert got[0]["first"] == 1 and got[0]["last"] == 3 and got[0]["rows"] == 3
  assert got[0]["a"] == pytest.approx(2.0)            # (1 + 2 + 3) / 3
  assert got[0]["s"] == pytest.approx(1.0)            # the NaN is left out
  assert got[1]["a"] == pytest.approx(5.0)            # (4 + 5 + 6) / 3
  assert curve.default_ends(rows, 4) == [4, 6]
  empty = curve.window_means(rows, ["a"], [100], window=3)[0]
  assert empty["rows"] == 0 and math.isnan(empty["a"])


def test_resumed_iterations_keep_the_last_row(tmp_path):
  p = tmp_path / "m.jsonl"
  _write(p, [{"iteration": 1, "a": 1.0}, {"iteration": 2, "a": 2.0},
             {"iteration": 2, "a": 4.0}])
  rows = curve.read_metrics(str(p))
  assert [r["a"] for r in rows] == [1.0, 4.0]


def test_curve_command_table_and_json(tmp_path, capsys):
  _write(tmp_path / "metrics.jsonl",
         [{"iteration": i, "episode/length": 10.0 * i} for i in range(1, 5)])
  out = tmp_path / "c.json"
  assert main(["curve", str(tmp_path), "--window", "2", "--at", "2,4",
               "--json", str(out)]) == 0
  text = capsys.readouterr().out
  assert "| iterations | episode/length |" in text
  assert "| 1-2 | 15 |" in text and "| 3-4 | 35 |" in text
  r = json.loads(out.read_text())
  assert [e["episode/length"] for e in r["rows"]] == [15.0, 35.0]


def test_bad_input_names_the_file_and_line(tmp_path, capsys):
  p = tmp_path / "m.jsonl"
  p.write_text('{"iteration": 1}\n{not json\n')
  assert main(["curve", str(p), "--keys", "x"]) == 2
  assert f"{p}: line 2: not JSON" in capsys.readouterr().err
  p.write_text('{"iteration": 1, "a": 1}\n')
  assert main(["curve", str(p), "--keys", "b"]) == 2
  assert "no row has ['b']" in capsys.readouterr().err
  assert main(["curve", str(tmp_path / "none")]) == 2
