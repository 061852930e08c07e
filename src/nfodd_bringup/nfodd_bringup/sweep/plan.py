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
Planning a sweep: seeds, ``--set`` values, and one :class:`RunSpec` per run, all checked first.

Every combination of seeds x the cartesian product of the ``--set`` values is one run. A run is
keyed by its id, a hash of the fully resolved scenario (name, seed, duration and every node
parameter, ``Scenario.to_json``), so a re-run with the same ``--out`` can skip the runs already
done. Every parameter combination is built once (as ``nfodd run`` would) before anything runs,
so a bad value is one line (:class:`SweepError`), not a column of failed rows.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

#: the last command's plan (scenario, seeds, parameter values), in the output directory
PLAN_JSON = "sweep.json"
#: with ``--bags``: each run's bag in ``<out>/bags/<run-id>/``
BAGS = "bags"


class SweepError(Exception):
    """A user error, printed as one line before anything runs."""


def parse_seeds(text: str) -> List[int]:
    """``"1-50"``, ``"3"``, ``"1,4,10-12"`` -> sorted unique seeds."""
    seeds: set = set()
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part[1:]:
                a, b = part.split("-", 1) if not part.startswith("-") else (part, "")
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise SweepError(f"--seeds: '{part}' is not a seed or a range like 1-50") from None
    if any(s < 0 for s in seeds):
        raise SweepError("--seeds: seeds must be >= 0")
    return sorted(seeds)


def node_parameters() -> Dict[str, set]:
    """Node name -> the parameter names it declares (as the graph's nodes declare them)."""
    import dataclasses

    from nfodd_aic.controller import ControllerConfig
    from nfodd_aic.modeler import ModelerConfig
    from nfodd_plant_sim.plant import FIELD_SECTION
    from nfodd_sensors.ldv import LdvConfig, describe_dual_ldv_config
    return {
        "plant_sim": set(FIELD_SECTION) | {f"{s}.{k}" for k, s in FIELD_SECTION.items()},
        "ldv_sensors": ({d["name"] for d in describe_dual_ldv_config()}
                        | {f.name for f in dataclasses.fields(LdvConfig)}),
        "adaptive_modeler": {f.name for f in dataclasses.fields(ModelerConfig)},
        "inverse_controller": {f.name for f in dataclasses.fields(ControllerConfig)},
    }


def resolve_key(key: str, known: Optional[Mapping[str, set]] = None) -> Tuple[str, str]:
    """``node.param`` or a bare ``param`` declared by exactly one node -> (node, param)."""
    known = node_parameters() if known is None else known
    node, _, name = key.partition(".")
    if name and node in known:
        if name not in known[node]:
            raise SweepError(f"--set {key}: node {node} has no parameter '{name}'")
        return node, name
    owners = [n for n, names in known.items() if key in names]
    if not owners:
        raise SweepError(f"--set {key}: no node declares a parameter '{key}' (write node.param; "
                         f"nodes: {', '.join(known)})")
    if len(owners) > 1:
        raise SweepError(f"--set {key}: declared by {', '.join(owners)}; write "
                         f"{owners[0]}.{key}")
    return owners[0], key


def parse_set(text: str, known: Optional[Mapping[str, set]] = None
              ) -> Tuple[str, List[Any]]:
    """
    ``key=v1,v2`` -> ("node.param", [v1, v2]).

    Each value is read as ``ros2 run ... -p key:=value`` reads it (rcl_yaml_param_parser:
    :mod:`nfodd_bringup.ros_yaml`): ``4e-3`` a double, ``6`` an integer, ``true`` a bool,
    ``prbs`` and ``'6'`` strings.
    """
    import yaml

    from ..ros_yaml import load
    key, eq, vals = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise SweepError(f"--set {text}: expected key=value[,value...]")
    node, name = resolve_key(key, known)
    values = []
    for v in vals.split(","):
        v = v.strip()
        if not v:
            raise SweepError(f"--set {text}: empty value")
        try:
            parsed = load(v)
        except yaml.YAMLError:
            raise SweepError(f"--set {text}: '{v}' is not a YAML scalar") from None
        if isinstance(parsed, (dict, list)) or parsed is None:
            raise SweepError(f"--set {text}: '{v}' is not a scalar value")
        values.append(parsed)
    if len(set(map(repr, values))) != len(values):
        raise SweepError(f"--set {text}: a value is given twice")
    return f"{node}.{name}", values


@dataclass
class RunSpec:
    """One run: what a worker needs (the resolved scenario as JSON) and its table key."""

    run_id: str
    scenario: str
    seed: int
    duration_s: float
    params: Dict[str, Any]            # swept "node.param" -> value
    scenario_json: str
    bag_dir: Optional[str] = None

    def to_task(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Plan:
    scenario: str
    seeds: List[int]
    sets: Dict[str, List[Any]]
    duration_s: float
    runs: List[RunSpec] = field(default_factory=list)
    #: the paper experiment the base scenario's parameters reproduce (None: no paper bars)
    paper_experiment: Optional[str] = None

    @property
    def swept(self) -> List[str]:
        """Return the keys given more than one value (the others only set a parameter)."""
        return [k for k, v in self.sets.items() if len(v) > 1]

    @property
    def combinations(self) -> int:
        return math.prod(len(v) for v in self.sets.values()) if self.sets else 1

    def to_json(self) -> str:
        return json.dumps({"scenario": self.scenario, "seeds": self.seeds, "sets": self.sets,
                           "duration_s": self.duration_s, "runs": len(self.runs)}, indent=2)


def run_id_of(scenario_json: str) -> str:
    return hashlib.sha1(scenario_json.encode("utf-8")).hexdigest()[:12]


def plan_sweep(scenario: str, seeds: Optional[Sequence[int]], sets: Sequence[str],
               duration_s: Optional[float] = None, bags_root: Optional[Path] = None) -> Plan:
    """Every run of a sweep, each parameter combination checked before anything runs."""
    from nfodd_common.params import ConfigError

    from ..analysis_spec import MetricsError, analysis_spec
    from ..inprocess import build_stages
    from ..scenarios import load_scenario
    try:
        base = load_scenario(scenario, duration_s=duration_s)
        experiment = analysis_spec(base).paper_experiment
    except (ConfigError, MetricsError) as e:
        raise SweepError(f"{scenario}: {e}") from None
    known = node_parameters()
    parsed: Dict[str, List[Any]] = {}
    for s in sets:
        key, values = parse_set(s, known)
        if key in parsed:
            raise SweepError(f"--set {key} is given twice")
        parsed[key] = values
    seeds = list(seeds) if seeds else [base.seed]
    plan = Plan(scenario=base.name, seeds=seeds, sets=parsed, duration_s=base.duration_s,
                paper_experiment=experiment)
    keys = list(parsed)
    combos = [dict(zip(keys, vals)) for vals in itertools.product(*(parsed[k] for k in keys))]
    for combo in combos:  # every node parameter checked, as `nfodd run` does
        scn = _apply(load_scenario(scenario, seed=seeds[0], duration_s=duration_s), combo)
        try:
            build_stages(scn)
            scn.metrics_spec()
        except (ConfigError, MetricsError, ValueError) as e:
            what = " ".join(f"{k}={v}" for k, v in combo.items())
            raise SweepError(f"--set {what}: {e}" if what else f"{scenario}: {e}") from None
    for seed in seeds:  # seeds outer: an interrupted sweep has covered every combination evenly
        for combo in combos:
            scn = _apply(load_scenario(scenario, seed=seed, duration_s=duration_s), combo)
            sj = scn.to_json()
            rid = run_id_of(sj)
            bag = os.fspath(Path(bags_root).resolve() / rid) if bags_root is not None else None
            plan.runs.append(RunSpec(run_id=rid, scenario=scn.name, seed=seed,
                                     duration_s=scn.duration_s, params=dict(combo),
                                     scenario_json=sj, bag_dir=bag))
    return plan


def _apply(scn, combo: Mapping[str, Any]):
    for key, value in combo.items():
        node, name = key.split(".", 1)
        scn.params.setdefault(node, {})[name] = value
    return scn
