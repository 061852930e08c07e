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

"""
The journal and the table of a sweep: one row per run.

- ``runs.jsonl`` (:class:`Journal`): one JSON object per finished run, appended and flushed as
  each run ends; the source of truth for resuming. A torn last line (a killed sweep) is skipped.
- ``runs.parquet``, ``runs.csv`` (:func:`write_table`): the journal's last record per run id,
  columns in :func:`table_columns` order, each file replaced atomically.

A row's ``status`` is :data:`STATUS_OK`, :data:`STATUS_FAILED` (the run raised; ``error`` says
what) or :data:`STATUS_DIVERGED` (it finished with non-finite values or contact after take-off;
``error`` says why).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Sequence

JOURNAL = "runs.jsonl"
TABLE_PARQUET = "runs.parquet"
TABLE_CSV = "runs.csv"

STATUS_OK, STATUS_FAILED, STATUS_DIVERGED = "ok", "failed", "diverged"
#: the AIC switched itself off (``nfodd run`` exit 4); the cause is in the error column
STATUS_DEGRADED = "degraded"


class Journal:
    """Append-only JSON lines, one per finished run; a torn last line (a kill) is skipped."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: Dict[str, dict] = {}
        self.skipped_lines = 0
        if self.path.exists():
            for line in self.path.read_text(encoding="utf-8").splitlines():
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                    self.rows[row["run_id"]] = row
                except (ValueError, KeyError, TypeError):
                    self.skipped_lines += 1
        self._fh = None

    def append(self, row: dict) -> None:
        if self._fh is None:
            torn = self.path.exists() and self.path.stat().st_size > 0 and \
                not self.path.read_bytes().endswith(b"\n")
            self._fh = open(self.path, "a", encoding="utf-8")
            if torn:
                self._fh.write("\n")
        self._fh.write(json.dumps(row, sort_keys=True) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.rows[row["run_id"]] = row

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


#: the row's key columns, first in the table
FIRST_COLUMNS = ("run_id", "scenario", "seed", "duration_s")
#: the run facts that are not metrics, last in the table
LAST_COLUMNS = ("takeoff_time_s", "touchdown_time_s",
                "drive_limited_samples", "missing_metrics", "warnings", "bag", "worker",
                "finished_utc")


def table_columns(rows: Iterable[Mapping], param_keys: Sequence[str] = ()) -> List[str]:
    """Column order: key, swept parameters, status/error/wall time, metrics, run facts."""
    seen: Dict[str, None] = {}
    for r in rows:
        for k in r:
            seen.setdefault(k, None)
    params = [k for k in param_keys if k in seen] + \
        sorted(k for k in seen if "." in k and k not in param_keys)
    head = [c for c in FIRST_COLUMNS if c in seen] + params + \
        [c for c in ("status", "error", "wall_s") if c in seen]
    tail = [c for c in LAST_COLUMNS if c in seen]
    metrics = [k for k in seen if k not in head and k not in tail]
    return head + metrics + tail


def rows_frame(rows: Sequence[Mapping], param_keys: Sequence[str] = ()):
    import pandas as pd
    cols = table_columns(rows, param_keys)
    df = pd.DataFrame(list(rows), columns=cols)

    def absent(v) -> bool:
        return v is None or (isinstance(v, float) and math.isnan(v))

    for c in df.columns:  # Parquet needs one type per column: mixed values become text
        if df[c].dtype == object:
            vals = [v for v in df[c] if not absent(v)]
            kinds = {type(v) for v in vals}
            if kinds and kinds != {str} and kinds != {bool}:
                df[c] = [None if absent(v) else str(v) for v in df[c]]
            else:
                df[c] = [None if absent(v) else v for v in df[c]]
    return df


def write_table(out: Path, rows: Sequence[Mapping], param_keys: Sequence[str] = ()) -> List[Path]:
    """runs.parquet (if pyarrow is there) and runs.csv, each replaced atomically."""
    import importlib.util
    df = rows_frame(rows, param_keys)
    targets = [(out / TABLE_CSV, df.to_csv)]
    if importlib.util.find_spec("pyarrow") is not None:
        targets.append((out / TABLE_PARQUET, df.to_parquet))
    for path, write in targets:
        tmp = path.with_name(path.name + ".tmp")
        write(tmp, index=False)
        os.replace(tmp, path)
    return [path for path, _ in targets]


def read_table(out: Path):
    """Read the table of a sweep directory (Parquet if present, else CSV) as a DataFrame."""
    import pandas as pd
    out = Path(out)
    if (out / TABLE_PARQUET).exists():
        return pd.read_parquet(out / TABLE_PARQUET)
    return pd.read_csv(out / TABLE_CSV)
