"""Metrics: Wilson intervals against closed-form values, outcome classification, SR+CR+TR = 100 %."""
import math

import numpy as np
import pytest

from lstp_jax import metrics as M


def test_wilson_closed_form():
    # k = 8 of n = 10, z = 1.96: centre (p + z²/2n)/(1 + z²/n), half z/(1+z²/n) sqrt(p(1-p)/n + z²/4n²)
    lo, hi = M.wilson_interval(8, 10, z=1.96)
    assert lo == pytest.approx(0.49016, abs=1e-4) and hi == pytest.approx(0.94332, abs=1e-4)
    # k = 0: [0, z²/(n + z²)]; k = n: [n/(n + z²), 1]
    z = M.Z95
    lo, hi = M.wilson_interval(0, 1000)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(z * z / (1000 + z * z), rel=1e-9)
    lo, hi = M.wilson_interval(50, 50)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(50 / (50 + z * z), rel=1e-9)
    # symmetric about 1/2 for k = n/2, and always contains p
    lo, hi = M.wilson_interval(500, 1000)
    assert lo + hi == pytest.approx(1.0) and lo < 0.5 < hi
    assert all(math.isnan(v) for v in M.wilson_interval(0, 0))
    with pytest.raises(ValueError):
        M.wilson_interval(3, 2)


def test_classify_hand_made():
    T = 100
    assert M.classify(40, None, T) == M.SUCCESS
    assert M.classify(None, 30, T) == M.COLLISION
    assert M.classify(50, 30, T) == M.COLLISION  # collided first
    assert M.classify(30, 50, T) == M.SUCCESS  # arrived before a (later) collision
    assert M.classify(30, 30, T) == M.COLLISION  # same step: collision wins (as the simulator)
    assert M.classify(None, None, T) == M.TRAP
    assert M.classify(150, None, T) == M.TRAP  # arrival after T_max does not count
    assert M.classify(None, 101, T) == M.TRAP
    assert M.classify(100, None, T) == M.SUCCESS  # exactly at T_max counts
    assert list(M.outcomes_from_flags([True, False, False, True], [False, True, False, True])) == [
        M.SUCCESS, M.COLLISION, M.TRAP, M.COLLISION]


def test_summary_sums_to_100_and_AS():
    recs = M.make_records([0, 1, 2], arrived=[[True, False], [True, False], [False, False]],
                          collided=[[False, True], [False, False], [False, True]],
                          steps=[[10, 5], [30, 100], [100, 7]])
    assert [r["outcome"] for r in recs] == ["success", "collision", "success", "trap", "trap", "collision"]
    assert recs[3] == {"episode": 1, "agent": 1, "outcome": "trap", "steps": 100}
    s = M.summarize(recs)
    assert s["trials"] == 6 and s["counts"] == {"success": 2, "collision": 2, "trap": 2}
    assert s["SR"] + s["CR"] + s["TR"] == pytest.approx(100.0)
    assert s["SR"] == pytest.approx(100 / 3) and s["AS"] == pytest.approx(20.0) and s["AS_std"] == pytest.approx(10.0)
    lo, hi = M.wilson_interval(2, 6)
    assert s["SR_ci"] == pytest.approx([100 * lo, 100 * hi])
    rng = np.random.default_rng(0)
    many = [{"episode": i, "agent": 0, "outcome": M.OUTCOMES[rng.integers(3)], "steps": 1} for i in range(997)]
    s = M.summarize(many)
    assert s["SR"] + s["CR"] + s["TR"] == pytest.approx(100.0, abs=1e-9)
    s = M.summarize([{"outcome": "trap", "steps": 5}])
    assert math.isnan(s["AS"]) and s["TR"] == 100.0
    with pytest.raises(ValueError, match="unknown outcome"):
        M.summarize([{"outcome": "lost", "steps": 1}])


def test_markdown_table_layout():
    s = M.summarize([{"outcome": "success", "steps": 300}] * 3 + [{"outcome": "collision", "steps": 9}])
    s["policy"] = "NH-ORCA"
    t = M.markdown_table([s], title="Table I", paper=M.PAPER_TABLE1, notes=["* a note"])
    lines = t.splitlines()
    assert lines[0] == "| Table I | SR % | CR % | TR % | AS | trials |"
    assert lines[2].startswith("| NH-ORCA | 75.00 [") and "| 300.00 | 4 |" in lines[2]
    assert lines[3] == "| NH-ORCA (paper) | 79.20 | 17.80 | 3.00 | 342.49 | 1000 |"
    assert "LSTP-Net" not in t and t.endswith("* a note")
    # SPEC §9 rows as data; each paper row sums to ~100 %
    assert M.PAPER_TABLE2["LSTP-Net"] == {"SR": 92.97, "CR": 2.63, "TR": 4.40, "AS": 822.77}
    for tab in (M.PAPER_TABLE1, M.PAPER_TABLE2, M.ORIG_CODE_TABLE1, M.ORIG_CODE_TABLE2):
        assert len(tab) == 5
        for row in tab.values():
            assert abs(row["SR"] + row["CR"] + row["TR"] - 100) < 0.15
    # reference row sets with their own labels and trial counts
    t2 = M.markdown_table([s], references=M.REFERENCES["table1-orig"])
    assert "| NH-ORCA (paper) | 79.20 |" in t2 and "| NH-ORCA (orig code) | 41.80 | 31.50 | 26.70 | 1361.00 | 1000 |" in t2
    assert set(M.REFERENCES) == {"table1", "table2", "table1-orig", "table2-orig"}


def test_strict_json():
    import json
    from lstp_jax.metrics import strict_json
    doc = {"a": float("nan"), "b": [np.float32(1.5), np.int64(3), float("inf")], "c": (np.float64(-np.inf), "x")}
    out = strict_json(doc)
    assert out == {"a": None, "b": [1.5, 3, None], "c": [None, "x"]}
    json.dumps(out, allow_nan=False)  # strict JSON
