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
The verdict of a run: its metrics, status, one-line reasons and exit code, decided once.

:func:`judge` turns what a run left (:class:`RunRecord`: per-sample signals, the accepted
setpoints, the control_enabled changes, the divergence guards' actions, the supervisor's own
transitions when known) into an :class:`Outcome`. ``nfodd run`` (both backends), ``nfodd
analyse`` and the sweep's tasks all call it; a record comes from an in-process result
(:func:`record_from_result`) or from a bag (``analyse.record_from_bag``), the same samples and
the same events either way.

Status and exit code (:data:`EXIT_STATUS` is the table ``nfodd run --help`` prints):

``fault`` (3)
    the safety supervisor ended the run not ok (retracted and did not reload, parked), the
    head touched the disk after take-off, or the head never took off although the run lasted
    :data:`TAKEOFF_DEADLINE_S`
``degraded`` (4)
    the head flew safely but the AIC did not do its job: it switched itself off (its divergence
    guard, or an LDV dropout past its limit), it ended the run frozen (adaptation stopped, the
    drive on its last good weights), or the flying height ended away from its setpoint (the
    mean over the last :data:`END_WINDOW_S` of valid LDV samples more than
    :data:`SETPOINT_BAND_FRACTION` of the setpoint off; a flying-height run that lasted
    :data:`END_SETTLE_S` past the control start)
``ok`` (0)
    none of these

A fault outranks degraded. ``Outcome.lines``: each note, then one line of every degraded
cause, then one of every fault cause (the exit's cause last).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T

from .analysis_spec import AnalysisSpec

EXIT_OK = 0
EXIT_ERROR = 2
EXIT_FAULT = 3
EXIT_DEGRADED = 4
STATUS_EXIT = {"ok": EXIT_OK, "fault": EXIT_FAULT, "degraded": EXIT_DEGRADED}

#: a run this long whose head never flew (10 ms above the disk) is a fault: the shipped disks
#: take off during the spin-up, well inside it
TAKEOFF_DEADLINE_S = 1.0
#: the end-of-run window whose mean flying height is compared with the setpoint
END_WINDOW_S = 0.5
#: how far (fraction of the setpoint) that mean may be from the setpoint
SETPOINT_BAND_FRACTION = 0.05
#: a flying-height run is judged at its setpoint once it lasted this long past the control start
END_SETTLE_S = 1.0

EXIT_STATUS = (
    "Exit status: 0 ok (the head flew, the supervisor ended ok, the AIC adapted to the end and "
    "a flying-height run ended at its setpoint); 2 error (bad arguments or scenario, no room "
    "for the bag, a node of the graph died: the metrics of the partial bag are still "
    "written); 3 fault (the safety supervisor retracted the head and did not reload, the head "
    "touched the disk, or it never took off); 4 degraded (the head flew but the AIC switched "
    "itself off, ended the run frozen, or the flying height ended away from its setpoint); "
    "128 + N stopped by signal N (130 SIGINT, 143 SIGTERM, 129 SIGHUP: every node stopped, "
    "the bag closed). A fault or degraded run prints one line naming each cause after the "
    "bag, JSON and report are written.")


@dataclass
class RunRecord:
    """What a run left, from either backend or a bag (the verdict's input)."""

    #: topic -> per-sample values; element i is sample ``first_samples.get(topic, 0) + i``
    signals: Mapping[str, np.ndarray]
    first_samples: Mapping[str, int] = field(default_factory=dict)
    #: decoded Setpoint / ControlEnabled messages (dicts with sample_index); None: not recorded
    setpoints: Optional[List[dict]] = None
    enabled: Optional[List[dict]] = None
    #: guard topic -> decoded GuardEvent messages (None: not recorded)
    guards: Mapping[str, Optional[List[dict]]] = field(default_factory=dict)
    #: the supervisor's own transitions with reasons (an in-process run's stats), if known
    transitions: Optional[Sequence[Mapping]] = None
    #: notes on how the samples were placed (holes, receive times, a late start)
    notes: List[str] = field(default_factory=list)


@dataclass
class Outcome:
    """A run's verdict: metrics, status (ok / fault / degraded), why, exit code."""

    metrics: Dict[str, object]
    status: str
    #: (kind, text), kind one of fault, degraded, note: one line each
    lines: List[Tuple[str, str]]
    notes: List[str]

    @property
    def exit_code(self) -> int:
        return STATUS_EXIT[self.status]

    @property
    def reasons(self) -> List[str]:
        """Return the fault and degraded lines (empty for an ok run)."""
        return [t for k, t in self.lines if k != "note"]

    def to_json(self) -> dict:
        return {"status": self.status, "exit_code": self.exit_code,
                "lines": [{"kind": k, "text": t} for k, t in self.lines]}


def _guard_messages(records) -> List[dict]:
    return [{"sample_index": int(k), "action": a, "state": st, "reason": why}
            for k, a, st, why in records]


def record_from_result(result) -> RunRecord:
    """Return the record of an in-process run (``inprocess.RunResult``)."""
    ev = result.events

    def msgs(topic, key):
        if topic not in ev:
            return None
        return [{"sample_index": k, key: v, "source": src} for k, v, src in ev[topic]]

    guards = {t: (_guard_messages(ev[t]) if t in ev else None)
              for t in (T.AIC_CONTROLLER_GUARD, T.AIC_MODEL_GUARD)}
    return RunRecord(signals=result.signals, setpoints=msgs(T.ACCEPTED_SETPOINT, "setpoint_nm"),
                     enabled=msgs(T.CONTROL_ENABLED, "enabled"), guards=guards,
                     transitions=result.stats.get("supervisor", {}).get("transitions"))


def run_metrics(spec: AnalysisSpec, rec: RunRecord) -> Dict[str, object]:
    """Every metric of a run: the signals' (metrics.py), the setpoints', the guards'."""
    from .analyse import add_event_metrics, add_guard_metrics, setpoint_pairs
    from .metrics import compute_metrics
    metrics = compute_metrics(spec, rec.signals, rec.transitions,
                              setpoints=setpoint_pairs(rec.setpoints),
                              first_samples=rec.first_samples)
    add_event_metrics(metrics, spec, rec.setpoints, rec.enabled)
    add_guard_metrics(metrics, rec.guards)
    return metrics


def _valid_ldv(rec: RunRecord, topic: str) -> Optional[np.ndarray]:
    """Return a topic's samples (from sample 0, NaN where not recorded), LDV-invalid ones NaN."""
    x = rec.signals.get(topic)
    if x is None or not len(x):
        return None
    x = np.asarray(x, dtype=float)
    k0 = int(rec.first_samples.get(topic, 0))
    x = np.concatenate([np.full(k0, np.nan), x]) if k0 else x.copy()
    v = rec.signals.get(T.LDV_VALIDITY)
    if v is not None and len(v):
        kv = int(rec.first_samples.get(T.LDV_VALIDITY, 0))
        v = np.asarray(v, dtype=float)
        bad = np.flatnonzero(v != 0.0) + kv
        x[bad[bad < x.size]] = np.nan
    return x


def end_setpoint_nm(spec: AnalysisSpec, metrics: Mapping) -> float:
    """Return the setpoint in force at the end: the last accepted one, else the scenario's."""
    acc = metrics.get("accepted_setpoints") or []
    return float(acc[-1]["setpoint_nm"]) if acc else float(spec.setpoint_nm)


def setpoint_reason(spec: AnalysisSpec, rec: RunRecord, metrics: Mapping) -> Optional[str]:
    """One line if a flying-height run ended away from its setpoint, else None."""
    if spec.kind != "flying_height":
        return None
    fh = _valid_ldv(rec, T.LDV_FLYING_HEIGHT_NM)
    if fh is None:
        return None
    end_s = fh.size * C.SAMPLE_PERIOD_S
    if end_s < spec.control_start_s + END_SETTLE_S:
        return None  # the AIC has not had time to bring it there
    last = fh[-C.samples(END_WINDOW_S):]
    if not np.any(np.isfinite(last)):
        return None  # the LDV saw nothing valid at the end: nothing to judge
    mean = float(np.nanmean(last))
    sp = end_setpoint_nm(spec, metrics)
    if math.isfinite(mean) and abs(mean - sp) <= SETPOINT_BAND_FRACTION * abs(sp):
        return None
    return (f"not at setpoint: the flying height ended at {mean:.0f} nm (mean of the last "
            f"{END_WINDOW_S:g} s) for a {sp:g} nm setpoint (band +/-"
            f"{100 * SETPOINT_BAND_FRACTION:g} %)")


def takeoff_reason(rec: RunRecord) -> Optional[str]:
    """One line if the head never flew in a run of at least TAKEOFF_DEADLINE_S, else None."""
    from .metrics import takeoff_sample
    fh = rec.signals.get(T.PLANT_FLYING_HEIGHT_NM)
    if fh is None or not len(fh) or rec.first_samples.get(T.PLANT_FLYING_HEIGHT_NM, 0):
        return None  # not recorded, or from mid-run: the take-off is not in it
    fh = np.asarray(fh, dtype=float)
    if takeoff_sample(fh) is not None or fh.size * C.SAMPLE_PERIOD_S < TAKEOFF_DEADLINE_S:
        return None
    return (f"the head never took off (no 10 ms flight in {fh.size * C.SAMPLE_PERIOD_S:g} s; "
            f"{int(np.count_nonzero(fh <= 0.0))} samples on the disk)")


def phases_note(spec: AnalysisSpec, rec: RunRecord) -> Optional[str]:
    """One line if the run ended before the AIC's control start (it measured no control)."""
    lengths = [len(v) + rec.first_samples.get(k, 0) for k, v in rec.signals.items()]
    if not lengths:
        return None
    end_s = max(lengths) * C.SAMPLE_PERIOD_S
    if end_s >= spec.control_start_s:
        return None
    return (f"the run ends at {end_s:g} s, before the AIC's control start at "
            f"{spec.control_start_s:g} s: it shows the identification and free flight only, "
            f"no control (the scenario's phases need a longer --duration)")


def judge(spec: AnalysisSpec, rec: RunRecord,
          metrics: Optional[Dict[str, object]] = None) -> Outcome:
    """
    Return the verdict of a run (module docstring): metrics, status, one line per reason.

    ``metrics``: already computed :func:`run_metrics` of ``rec`` (else computed here).
    """
    from .metrics import aic_degraded, aic_frozen, supervisor_fault, supervisor_note
    metrics = run_metrics(spec, rec) if metrics is None else metrics
    faults, degraded, notes = [], [], []
    fault = supervisor_fault(metrics)
    if fault:
        faults.append(fault)
    never = takeoff_reason(rec)
    if never:
        faults.append(never)
    off = aic_degraded(metrics)
    if off:
        degraded.append(off + "; the head flew on the compensator loop")
    frozen = aic_frozen(metrics)
    if frozen:
        degraded.append(frozen)
    away = setpoint_reason(spec, rec, metrics) if not faults else None
    if away:
        degraded.append(away)
    note = supervisor_note(metrics)
    if note:
        notes.append(note)
    short = phases_note(spec, rec)
    if short:
        notes.append(short)
    # one line per kind, the exit's cause last
    lines = [("note", n) for n in notes]
    lines += [(kind, "; ".join(rs)) for kind, rs in (("degraded", degraded), ("fault", faults))
              if rs]
    status = "fault" if faults else "degraded" if degraded else "ok"
    return Outcome(metrics=metrics, status=status, lines=lines, notes=list(rec.notes))
