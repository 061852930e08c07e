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
The paper's experiments as ROS 2 parameter files (``share/nfodd_bringup/config/<name>.yaml``).

One YAML per experiment, in the ``ros__parameters`` format that ``ros2 run ... --ros-args
--params-file`` and launch files take: a ``/**`` section with the run-level keys (scenario,
seed, duration_s) and one section per node. The in-process runner reads the same files, so both
backends run the same configuration.

Scalars are typed as ROS 2's parameter-file parser types them (:mod:`.ros_yaml`: ``4e-3`` and
``1.0e9`` are doubles, ``'4e-3'`` a string). Every value is checked at load against the
parameter metadata the graph's nodes declare (type and range,
:func:`nfodd_common.params.check_entry`), so the in-process runner refuses what the nodes
refuse; an integer for a float parameter (``setpoint_nm: 1650``) is taken as a float on both
backends (the graph's params file gets ``1650.0``). A run-level key the nodes do not declare
(``duraton_s``) is refused with the nearest valid one; an empty file is refused.
"""

from __future__ import annotations

import difflib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import yaml

from nfodd_common.params import (RUN_PARAMS, UNBOUNDED_DURATION_S, ConfigError, check_entry,
                                 coerce_entry, describe, run_entry)

from . import ros_yaml

SCENARIOS = ("tracking", "hysteresis-50um", "hysteresis-5um", "flying-height-1650",
             "flying-height-800", "setpoint-steps")
NODES = ("plant_sim", "ldv_sensors", "adaptive_modeler", "inverse_controller")
NODE_NAMESPACE = "/nfodd"
RUN_KEYS = ("scenario", "seed", "duration_s")
#: the names a scenario file's ``/**`` section may hold: the run-level parameters every node
#: declares, and rclpy's own ``use_sim_time``
RUN_SECTION_KEYS = tuple(d["name"] for d in RUN_PARAMS) + ("use_sim_time",)


def nearest(name: str, choices) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` (difflib), or ``''``."""
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def node_param_entries(node: str) -> dict:
    """
    ``{name: describe() entry}`` of the parameters a node declares from its core's config.

    The node-only extras (plant_sim's flow window and clock period, the recorder's) are not
    here: the in-process runner has no use for them and the graph's nodes check them.
    """
    if node == "inverse_controller":
        from nfodd_aic.controller import ControllerConfig
        entries = describe(ControllerConfig)
    elif node == "adaptive_modeler":
        from nfodd_aic.modeler import ModelerConfig
        entries = describe(ModelerConfig)
    elif node == "plant_sim":
        import dataclasses
        from nfodd_plant_sim.plant import PlantConfig
        sections = PlantConfig()
        entries = [d for f in dataclasses.fields(PlantConfig)
                   for d in describe(type(getattr(sections, f.name)))]
    elif node == "ldv_sensors":
        from nfodd_sensors.ldv import LdvConfig, describe_dual_ldv_config
        entries = describe_dual_ldv_config() + describe(LdvConfig)
    else:
        entries = []
    return {d["name"]: d for d in entries}


def check_node_params(node: str, values: dict, where: str = "") -> dict:
    """
    Check a node's values against the metadata its node declares; return them ROS-typed.

    Known names are type- and range-checked (one-line :class:`ConfigError`) and an int for a
    float parameter becomes a float; other names are left for the cores to refuse.
    """
    entries = node_param_entries(node)
    out = {}
    for k, v in values.items():
        d = entries.get(k)
        if d is not None:
            if v is None:
                raise ConfigError(f"{where}{node}: parameter '{k}' has no value")
            try:
                check_entry(d, v)
            except ConfigError as exc:
                raise ConfigError(f"{where}{node}: {exc}") from None
            v = coerce_entry(d, v)
        out[k] = v
    return out


def check_setpoint_schedule(ctrl: dict, where: str = "") -> None:
    """Check the controller's setpoint_schedule as its core does (one-line ConfigError)."""
    if not ctrl.get("setpoint_schedule"):
        return
    from nfodd_aic.controller import setpoint_schedule_samples
    try:
        setpoint_schedule_samples(ctrl["setpoint_schedule"])
    except ValueError as exc:
        raise ConfigError(f"{where}inverse_controller: {exc}") from None
    mode = ctrl.get("mode", "flying_height")
    if mode != "flying_height":
        raise ConfigError(f"{where}inverse_controller: setpoint_schedule is for flying_height "
                          f"mode, not {mode}")


def check_run_value(name: str, value: Any, where: str = "") -> Any:
    """Check a run-level value (seed, duration_s, ...) as the nodes do; return it typed."""
    d = run_entry(name)
    try:
        return coerce_entry(d, check_entry(d, value))
    except ConfigError as exc:
        raise ConfigError(f"{where}{exc}") from None


def config_dir() -> Path:
    """
    Return the directory of the scenario parameter files.

    The installed share/nfodd_bringup/config, or the source tree's config/ when run from src.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        d = Path(get_package_share_directory("nfodd_bringup")) / "config"
        if d.is_dir():
            return d
    except Exception:  # not installed, or no ament index in this environment
        pass
    return Path(__file__).resolve().parent.parent / "config"


def scenario_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ConfigError(f"scenario file {p} does not exist")
        return p
    if name_or_path not in SCENARIOS:
        raise ConfigError(f"unknown scenario '{name_or_path}' "
                          f"(choose from: {', '.join(SCENARIOS)}, or give a .yaml file)")
    return config_dir() / f"{name_or_path}.yaml"


@dataclass
class Scenario:
    """A resolved experiment: run-level settings and each node's parameter overrides."""

    name: str
    seed: int
    duration_s: float
    params: dict = field(default_factory=dict)  # node name -> {param: value}
    path: Optional[str] = None

    def node_params(self, node: str) -> dict:
        return dict(self.params.get(node, {}))

    @property
    def controller(self) -> dict:
        return self.node_params("inverse_controller")

    def analysis_spec(self):
        """
        Return what the analysis needs (kind, phase times, setpoint, windows).

        Derived in analysis_spec.py.
        """
        from .analysis_spec import analysis_spec
        return analysis_spec(self)

    def metrics_spec(self) -> dict:
        """``analysis_spec().to_dict()``: what a bag records as custom_data scenario_params."""
        return self.analysis_spec().to_dict()

    def to_params_yaml(self) -> str:
        """
        Render this scenario as a ROS 2 parameter file.

        It is what the graph's nodes are started with.
        """
        doc: dict[str, Any] = {"/**": {"ros__parameters": {
            "scenario": self.name, "seed": self.seed, "duration_s": float(self.duration_s)}}}
        for node in NODES:  # values set after load (a sweep's --set) get ROS types too
            values = check_node_params(node, self.node_params(node))
            doc[f"{NODE_NAMESPACE}/{node}"] = {"ros__parameters": values}
        return yaml.safe_dump(doc, sort_keys=False)

    def to_json(self) -> str:
        return json.dumps({"name": self.name, "seed": self.seed, "duration_s": self.duration_s,
                           "params": self.params}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "Scenario":
        d = json.loads(text)
        return cls(name=d["name"], seed=int(d["seed"]), duration_s=float(d["duration_s"]),
                   params=d.get("params", {}))


def load_scenario(name_or_path: str, seed: Optional[int] = None,
                  duration_s: Optional[float] = None, unbounded_ok: bool = False,
                  check_nodes: bool = True) -> Scenario:
    """
    Load a scenario file; ``seed`` and ``duration_s`` override the file's.

    A duration of 0 (unbounded, until Ctrl-C: nodes started by hand) is refused unless
    ``unbounded_ok`` (the graph's recorder): an experiment needs a duration.
    ``check_nodes=False``: the node sections are kept as written, not checked against the
    cores' parameter metadata nor the controller's setpoint_schedule rules (both import the
    cores: listing scenarios does not need them).
    """
    path = scenario_path(name_or_path)
    try:
        doc = ros_yaml.load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        why = " ".join(str(exc).split())
        raise ConfigError(f"cannot read scenario file {path}: {why}") from None
    if doc is None:
        raise ConfigError(f"{path}: is empty (a scenario is a ROS 2 parameter file: a '/**' "
                          "section with ros__parameters scenario, seed, duration_s, and one "
                          "section per node)")
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: is not a ROS 2 parameter file (its document "
                          f"is a {type(doc).__name__}, not a mapping of node sections)")
    run: dict = {}
    params: dict = {}
    for key, section in doc.items():
        values = (section or {}).get("ros__parameters", {}) if isinstance(section, dict) else None
        if values is None:
            raise ConfigError(f"{path}: section '{key}' has no ros__parameters")
        values = values or {}
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: section '{key}': ros__parameters is not a mapping of "
                              "parameter names to values")
        if key in ("/**", "**"):
            for k in values:
                if k not in RUN_SECTION_KEYS:
                    raise ConfigError(f"{path}: section '{key}': unknown run-level parameter "
                                      f"'{k}'{nearest(str(k), RUN_SECTION_KEYS)} (run-level: "
                                      f"{', '.join(RUN_SECTION_KEYS)}; a node's parameters go "
                                      "in its own section)")
            run.update(values)
            continue
        node = key.rsplit("/", 1)[-1]
        if node not in NODES and node != "recorder":
            raise ConfigError(f"{path}: unknown node section '{key}' (nodes: {', '.join(NODES)})")
        params[node] = dict(values)
    where = f"{path}: "
    for key in RUN_SECTION_KEYS:
        if key in run and key != "use_sim_time":
            if run[key] is None:
                raise ConfigError(f"{where}parameter '{key}' has no value")
            run[key] = check_run_value(key, run[key], where)
    if check_nodes:
        for node, values in params.items():
            params[node] = check_node_params(node, values, where)
        check_setpoint_schedule(params.get("inverse_controller", {}), where)
    name = str(run.get("scenario", path.stem))
    seed = run.get("seed", 1) if seed is None else check_run_value("seed", seed, "--seed: ")
    dur = (run.get("duration_s", 10.0) if duration_s is None
           else check_run_value("duration_s", duration_s, "--duration: "))
    if dur == UNBOUNDED_DURATION_S and not unbounded_ok:
        where = where if duration_s is None else "--duration: "
        raise ConfigError(f"{where}duration_s = 0 (unbounded, until Ctrl-C) is for nodes "
                          "started by hand; a run needs a duration in the range (0, 600] s")
    return Scenario(name=name, seed=seed, duration_s=float(dur), params=params,
                    path=os.fspath(path))
