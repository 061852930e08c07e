# Copyright 2026 nfodd maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""The plain-text metrics table fits a terminal and keeps every word of every cell."""

from nfodd_bringup.report import format_table

VERDICT = ("degraded: the AIC froze at 6.1766 s and stayed frozen to the end (error energy "
           "2.053 > 2.031 (16 x baseline); adaptation frozen, last good weights of sample "
           "61590): the controller drove on its last good weights; not at setpoint: the flying "
           "height ended at 1353 nm (mean of the last 0.5 s) for a 1650 nm setpoint (exit 4)")
ROWS = [
    ("fh_variation_reduction_pct", "flying-height variation reduction (%)", "67 %", "71.2"),
    ("verdict", "run verdict (nfodd run exit status)", "", VERDICT),
    ("long_paper", "a metric whose paper value is long", "x " * 40, "1"),
]


def test_table_is_at_most_120_columns_and_loses_no_word():
    text = format_table(ROWS)
    lines = text.splitlines()
    assert max(len(ln) for ln in lines) <= 120, max(len(ln) for ln in lines)
    # the verdict's words, read back from its row and its continuation lines, in order
    start = next(i for i, ln in enumerate(lines) if ln.startswith("run verdict"))
    cells = []
    for ln in lines[start:]:
        label, _, rest = ln.partition(" | ")
        if cells and label.strip():
            break
        cells.append(rest.partition(" | ")[2].strip())
    assert " ".join(cells).split() == VERDICT.split()


def test_short_table_is_not_padded_to_the_terminal():
    text = format_table(ROWS[:1])
    assert max(len(ln) for ln in text.splitlines()) < 80
    assert text.splitlines()[2].split(" | ")[-1].strip() == "71.2"


def test_narrower_budget_is_respected():
    assert max(len(ln) for ln in format_table(ROWS, columns=100).splitlines()) <= 100


def test_counts_print_as_integers():
    from nfodd_bringup.report import fmt_metric
    assert fmt_metric("steps_not_settled", 0.0) == "0"
    assert fmt_metric("landed_samples_before_takeoff", 2486.0) == "2486"
    assert fmt_metric("supervisor_reloads", 3.0) == "3"
