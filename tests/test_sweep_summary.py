"""The sweep summary's statistics (pandas) against numpy computed here from the same values."""

import math

import numpy as np
import pytest

from nfodd_bringup.sweep import summary as S


def _rows():
    rng = np.random.default_rng(7)
    rows = []
    for i in range(37):
        v = float(rng.normal(96.0, 0.8))
        rows.append({"run_id": f"r{i}", "seed": i + 1, "status": "ok", "wall_s": 1.0 + 0.01 * i,
                     "fh_variation_reduction_pct": v if i % 9 else math.nan,
                     "fh_pp_after_nm": float(rng.uniform(30, 60)) if i != 4 else math.inf,
                     "label_only": "x", "flag": True, "alpha": [0.002, 0.004][i % 2]})
    return rows


def test_percentiles_match_numpy():
    rows = _rows()
    s = S.summarise("flying-height-1650", rows, paper_experiment="flying-height-1650")
    for key in ("fh_variation_reduction_pct", "fh_pp_after_nm"):
        vals = np.array([r[key] for r in rows], dtype=float)
        fin = vals[np.isfinite(vals)]
        m = s["metrics"][key]
        assert m["n"] == fin.size and m["non_finite"] == vals.size - fin.size
        for p in (5, 50, 95):
            assert m[f"p{p}"] == pytest.approx(float(np.percentile(fin, p)), rel=0, abs=1e-12)
        assert m["mean"] == pytest.approx(float(fin.mean()), rel=1e-15)
    # the worst reduction is the lowest (the paper bar is a lower bound)
    red = [r["fh_variation_reduction_pct"] for r in rows
           if math.isfinite(r["fh_variation_reduction_pct"])]
    assert s["metrics"]["fh_variation_reduction_pct"]["worst"] == min(red)
    assert "label_only" not in s["metrics"] and "flag" not in s["metrics"]


def test_groups_have_their_own_statistics():
    rows = _rows()
    s = S.summarise("flying-height-1650", rows, ["alpha"], "flying-height-1650")
    assert [g["params"] for g in s["groups"]] == [{"alpha": 0.002}, {"alpha": 0.004}]
    for g in s["groups"]:
        vals = np.array([r["fh_pp_after_nm"] for r in rows if r["alpha"] == g["params"]["alpha"]])
        fin = vals[np.isfinite(vals)]
        assert g["metrics"]["fh_pp_after_nm"]["p50"] == pytest.approx(float(np.median(fin)),
                                                                       abs=1e-12)
        assert g["runs"] == vals.size


def test_no_finite_value_gives_none():
    rows = [{"run_id": "a", "status": "failed", "wall_s": 1.0, "x_nm": math.nan}]
    m = S.summarise("tracking", rows)["metrics"]["x_nm"]
    assert m["n"] == 0 and m["p50"] is None and m["worst"] is None and m["mean"] is None


class _Tty:
    def __init__(self):
        import io
        self.buf = io.StringIO()

    def write(self, s):
        return self.buf.write(s)

    def flush(self):
        pass

    def isatty(self):
        return True


def test_sweep_progress_one_line_on_a_terminal_and_lines_in_a_log():
    import io

    from nfodd_bringup.sweep.execute import SweepProgress
    tty = _Tty()
    p = SweepProgress(4, 1, tty)
    for _ in range(3):
        p.update({"status": "ok"}, 1)
    text = tty.buf.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")  # one line, ended once at the end
    assert "sweep: 4/4 runs done, 0 failed" in text
    log = io.StringIO()
    p = SweepProgress(4, 1, log)
    for status in ("ok", "failed", "diverged"):
        p.update({"status": status}, 1)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and lines[-1].startswith("sweep: 4/4 runs done, 1 failed, "
                                                               "1 diverged")
