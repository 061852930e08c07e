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
The recorder's status file: how far a graph run got, for the launcher (no log parsing).

The recorder (``-p status_file:=PATH``) rewrites one small JSON object atomically (a temporary
file in the same directory, then ``os.replace``), so a reader sees the previous or the new
status, never half of one:

``{"state": "waiting" | "recording" | "done" | "closed", "recorded": int, "total": int,
"wall_s": float | null, "real_time_factor": float | null, "run_id": str, "gaps": [str],
"error": str, "counts": {topic: int}}``

``recorded``: complete samples written (every per-sample topic holds them); ``done``: the bag
is complete and closed; ``closed``: the bag was closed before it was complete (Ctrl-C);
``wall_s``: first sample to the end of the recording (set with ``done`` / ``closed``);
``run_id``: the run the recorder joined; ``gaps``: one line per per-sample topic gap or
misalignment the recorder found (empty: the topics advanced together); ``error``: why the
recorder gave up (e.g. the disk full: the path and the bytes written), empty if it did not;
``counts``: per per-sample topic, the next sample to write (1 + the last sample written: the
messages written in a recording from sample 0; they differ when a node stopped publishing: the
launcher waits for the survivors' last samples before it stops the recorder).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, Optional, Tuple

#: states of a recording; the last two mean the bag is closed
STATES = ("waiting", "recording", "done", "closed")


@dataclass(frozen=True)
class RunStatus:
    state: str
    recorded: int
    total: int
    wall_s: Optional[float] = None
    real_time_factor: Optional[float] = None
    run_id: str = ""
    gaps: Tuple[str, ...] = ()
    error: str = ""
    counts: Dict[str, int] = field(default_factory=dict)

    @property
    def closed(self) -> bool:
        """Whether the recorder has closed the bag (complete or not)."""
        return self.state in ("done", "closed")


def write_status(path: Path, status: RunStatus) -> None:
    """Replace the status file at ``path`` with ``status`` (atomically)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    d = asdict(status)
    d["gaps"] = list(status.gaps)
    tmp.write_text(json.dumps(d))
    os.replace(tmp, path)


def read_status(path: Path) -> Optional[RunStatus]:
    """Read the status at ``path``; None while there is none (not written yet, or unreadable)."""
    try:
        d = json.loads(Path(path).read_text())
        return RunStatus(state=str(d["state"]), recorded=int(d["recorded"]),
                         total=int(d["total"]), wall_s=d.get("wall_s"),
                         real_time_factor=d.get("real_time_factor"),
                         run_id=str(d.get("run_id", "")),
                         gaps=tuple(str(g) for g in d.get("gaps", ())),
                         error=str(d.get("error", "")),
                         counts={str(k): int(v) for k, v in d.get("counts", {}).items()})
    except (OSError, ValueError, KeyError, TypeError):
        return None
