"""nfodd analyse of a recording with holes (samples the recorder never got, as in a live
recording that fell behind): holes are reported as holes, never as supervisor transitions, and
the metrics table fits a terminal (long lists below it)."""

from __future__ import annotations

import json

import numpy as np

from nfodd_bringup import analyse
from nfodd_bringup.bag import BagWriter
from nfodd_bringup.metrics import supervisor_metrics
from nfodd_bringup.report import format_table
from nfodd_common import topics as T

from waveforms import t_axis  # tests/waveforms.py

FH_SCENARIO = {"name": "flying-height-1650", "identification_end_s": 0.2, "control_start_s": 0.3,
               "setpoint_nm": 1650.0}
#: supervisor codes written out (docs/plant.md section 9): ok, degraded, retracting, parked,
#: reloading
OK, DEGRADED, RETRACTING, PARKED, RELOADING = 0.0, 1.0, 2.0, 3.0, 5.0


def test_holes_in_the_state_codes_are_no_transitions():
    codes = np.array([OK] * 5 + [np.nan] * 3 + [OK] * 2 + [DEGRADED] * 3 + [np.nan]
                     + [DEGRADED, RETRACTING, PARKED, PARKED] + [np.nan] * 2 + [PARKED])
    m = supervisor_metrics(codes)
    assert [t["state"] for t in m["supervisor_transitions"]] == ["degraded", "retracting",
                                                                 "parked"]
    assert [t["t_s"] for t in m["supervisor_transitions"]] == [10e-4, 15e-4, 16e-4]
    assert m["supervisor_final_state"] == "parked"
    # a recording that starts in a hole, then parked: one transition, at the first sample
    m = supervisor_metrics(np.array([np.nan, np.nan, PARKED, PARKED]))
    assert [(t["t_s"], t["state"]) for t in m["supervisor_transitions"]] == [(2e-4, "parked")]


def test_the_table_fits_120_columns_and_lists_go_below_it():
    many = "; ".join(f"{i * 0.1:.4f} s parked" for i in range(40))
    rows = [("a", "short", "", "1.0"), ("supervisor_transitions", "supervisor transitions", "",
                                        many),
            ("b", "a label much longer than the forty characters of its column", "a paper text "
             "longer than its column", "a value")]
    text = format_table(rows)
    lines = text.splitlines()
    assert max(len(ln) for ln in lines) <= 120, text
    assert "40 entries, listed below" in text
    below = lines.index("supervisor transitions:")
    assert lines[below + 1:below + 41] == [f"  {i * 0.1:.4f} s parked" for i in range(40)]
    # nothing is lost: every word of the long label and paper text is in the table
    words = " ".join(lines[:below]).split()
    for w in ("forty", "characters", "column", "longer", "value"):
        assert w in words


def _holey_bag(path, n: int, holes):
    """A flying-height recording of n samples with every topic missing the samples ``holes``,
    the supervisor reloading 20 times (a long transition list)."""
    t = t_axis(n * 1e-4)
    rng = np.random.default_rng(1)
    fh = 1650 + 250 * np.sin(2 * np.pi * 90 * t) + rng.normal(0, 5, t.size)
    disk = 20000 + 1000 * np.sin(2 * np.pi * 90 * t)
    codes = np.zeros(n)
    for j in range(20):  # 20 episodes of retract -> park -> reload -> degraded -> ok
        a = 5000 + 400 * j
        codes[a:a + 50], codes[a + 50:a + 150], codes[a + 150:a + 200] = RETRACTING, PARKED, \
            RELOADING
        codes[a + 200:a + 300] = DEGRADED
    cols = {T.LDV_FLYING_HEIGHT_NM: fh, T.PLANT_FLYING_HEIGHT_NM: fh - 1.0,
            T.LDV_DISK_NM: disk, T.LDV_SLIDER_NM: disk + fh, T.PZT_DRIVE: np.sin(t),
            T.AIC_MODEL_ERROR_NM: 0.01 * disk, T.PLANT_SUPERVISOR_STATE: codes}
    keep = np.ones(n, bool)
    keep[holes] = False
    with BagWriter(path, custom_data={"scenario": "flying-height-1650",
                                      "scenario_params": json.dumps(FH_SCENARIO)}) as w:
        for k in np.flatnonzero(keep):
            for topic, v in cols.items():
                w.write_float64(topic, int(k), float(v[k]))
    return codes


def test_analyse_reports_holes_as_holes(tmp_path, capsys):
    n = 16000
    holes = np.r_[1000:1017, 5010:5040, 9000:10045]  # inside episodes and between them
    codes = _holey_bag(tmp_path / "bag", n, holes)
    assert analyse.main([str(tmp_path / "bag")]) == 0
    out, err = capsys.readouterr()
    assert "invalid" not in out
    # the table and what is listed below it (the first line names the bag: a path of any length)
    assert out.startswith("scenario: ")
    assert max(len(ln) for ln in out.splitlines()[1:]) <= 120, out
    # the holes: one warning per topic, naming how many samples are missing
    hole_lines = [ln for ln in err.splitlines() if "missing inside the recording" in ln]
    # (per topic the analysis reads: the flying heights and the supervisor's state among them)
    warned = {ln.split(": ")[1] for ln in hole_lines}
    assert {T.PLANT_FLYING_HEIGHT_NM, T.LDV_FLYING_HEIGHT_NM, T.PLANT_SUPERVISOR_STATE} <= warned, err
    assert all(f"{holes.size} sample(s) missing" in ln for ln in hole_lines), hole_lines
    # the transitions listed below the table are the recorded changes: five per episode
    # (retracting, parked, reloading, degraded, ok); the hole 5010-5039 inside the first retract
    # hides none, the hole 9000-10044 hides the episodes at 9000 and 9400 (5 each) and the
    # first three of the one at 9800 (its degraded shows at 10045, its ok at 10100): 87
    lines = out.splitlines()
    label = "safety supervisor transitions (time of the new state):"
    below = lines.index(label)
    listed = [ln.strip() for ln in lines[below + 1:] if ln.startswith("  ")]
    assert len(listed) == 87, listed
    assert listed[:5] == ["0.5000 s retracting", "0.5050 s parked", "0.5150 s reloading",
                          "0.5200 s degraded", "0.5300 s ok"]
    assert "1.0045 s degraded" in listed and "1.0100 s ok" in listed
    assert "87 entries, listed below" in out
    assert not np.isnan(codes).any()  # the holes are the bag's, not the run's
