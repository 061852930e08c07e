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
What every nfodd bag carries besides the topics, and writing the in-process run's bag.

Both backends describe a run with :func:`run_custom_data` (the graph's recorder and the
in-process runner alike), so ``nfodd analyse`` finds the scenario, the seed and the true plant's
frequency response in any bag either wrote.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from nfodd_common import topics as T

from . import bag as bagmod
from .scenarios import Scenario

KEY_SCENARIO_FULL = "nfodd_scenario"  # Scenario.to_json(): every node's parameters


def true_plant_frd(scn: Scenario, n: int = 200) -> str:
    """JSON frequency response of the head loop (linear part of P) for the Bode figure."""
    from nfodd_plant_sim.head import head_frequency_response  # the plant core: when writing
    from nfodd_plant_sim.plant import plant_config_from_mapping
    cfg = plant_config_from_mapping(scn.node_params("plant_sim"))
    f = np.logspace(0, np.log10(4999.0), n)
    h = head_frequency_response(cfg.head, f)
    return json.dumps({"freq_hz": f.round(4).tolist(), "mag": np.abs(h).tolist(),
                       "phase_deg": np.degrees(np.unwrap(np.angle(h))).tolist(),
                       "label": f"head loop ({cfg.head.head_loop}, {cfg.head.compensator} C_p), "
                                "linear, without hysteresis and air bearing"})


def run_custom_data(scn: Scenario, backend: str, wall_s: Optional[float] = None,
                    real_time_factor: Optional[float] = None) -> dict:
    d = {
        bagmod.KEY_SCENARIO: scn.name,
        bagmod.KEY_SCENARIO_PARAMS: json.dumps(scn.metrics_spec(), sort_keys=True),
        bagmod.KEY_SEED: str(scn.seed),
        bagmod.KEY_BACKEND: backend,
        bagmod.KEY_TRUE_PLANT_FRD: true_plant_frd(scn),
        KEY_SCENARIO_FULL: scn.to_json(),
    }
    if wall_s is not None:
        d[bagmod.KEY_WALL_CLOCK_S] = f"{wall_s:.3f}"
    if real_time_factor is not None:
        d[bagmod.KEY_REAL_TIME_FACTOR] = f"{real_time_factor:.3f}"
    return d


def write_events(w, events: dict) -> None:
    """Write the setpoints, control_enabled states and guard actions as the recorder does."""
    for k, value, source in events.get(T.ACCEPTED_SETPOINT, ()):
        w.write_event(T.ACCEPTED_SETPOINT, T.SETPOINT_TYPE, k, setpoint_nm=float(value),
                      source=str(source))
    for k, value, source in events.get(T.CONTROL_ENABLED, ()):
        w.write_event(T.CONTROL_ENABLED, T.CONTROL_ENABLED_TYPE, k, enabled=bool(value),
                      source=str(source))
    for topic in (T.AIC_CONTROLLER_GUARD, T.AIC_MODEL_GUARD):
        for k, action, state, reason in events.get(topic, ()):
            w.write_event(topic, T.GUARD_EVENT_TYPE, k, action=str(action), state=str(state),
                          reason=str(reason))


def _write_rest(w, result) -> None:
    """Write the weight snapshots and events of an in-process run (after its samples)."""
    for topic in (T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS):
        if topic in result.weights:
            idx, ws = result.weights[topic]
            for k, row in zip(idx.tolist(), ws):
                w.write_filter_weights(topic, int(k), row)
    write_events(w, getattr(result, "events", {}))


def write_inprocess_bag(result, bag_dir: Path) -> Path:
    """Write the in-process run as a bag with the same topics the graph's recorder writes."""
    custom = run_custom_data(result.scenario, "inprocess", result.wall_s, result.real_time_factor)
    with bagmod.BagWriter(bag_dir, custom_data=custom) as w:
        w.write_float64_block(0, result.signals)
        _write_rest(w, result)
    return Path(bag_dir)


class StreamedBag:
    """
    The in-process run's bag, written while it runs.

    ``run_inprocess(..., sink=bag.rows, weights_sink=bag.weights)``.

    Each window of rows and weight snapshots goes to the writer as it comes (the run holds a
    bounded window, not its samples); :meth:`finish` adds the weight snapshots the run still
    holds (none with ``weights_sink``), the events and the run's wall time, and closes the
    bag. Its messages are those :func:`write_inprocess_bag` writes of the
    same run. Use as a context manager: leaving it
    closes the bag whatever happened (a run stopped by a signal keeps the samples so far).
    """

    def __init__(self, scn: Scenario, bag_dir: Path, columns):
        self.bag_dir = Path(bag_dir)
        self._columns = tuple(columns)
        self._w = bagmod.BagWriter(bag_dir, custom_data=run_custom_data(scn, "inprocess"))
        for topic in self._columns:  # channels in column order, as the block writer registers
            self._w.write_float64_block(0, {topic: ()})

    def rows(self, k0: int, rows: np.ndarray) -> None:
        """Write the rows of samples k0 .. k0 + len(rows) - 1 (a :data:`..inprocess.RowSink`)."""
        self._w.write_float64_block(k0, {t: rows[:, i] for i, t in enumerate(self._columns)})

    def weights(self, ks: np.ndarray, model_w: np.ndarray, controller_w: np.ndarray) -> None:
        """Write the snapshots of samples ``ks`` (a :data:`..inprocess.WeightsSink`)."""
        for topic, ws in ((T.MODEL_WEIGHTS, model_w), (T.CONTROLLER_WEIGHTS, controller_w)):
            for k, row in zip(ks.tolist(), ws):
                self._w.write_filter_weights(topic, int(k), row)

    def finish(self, result) -> Path:
        """Write the run's snapshots, events and wall time; close the bag."""
        self._w.update_custom_data(run_custom_data(result.scenario, "inprocess", result.wall_s,
                                                   result.real_time_factor))
        _write_rest(self._w, result)
        self._w.close()
        return self.bag_dir

    def close(self) -> None:
        self._w.close()

    def __enter__(self) -> "StreamedBag":
        return self

    def __exit__(self, *exc) -> None:
        self._w.close()
