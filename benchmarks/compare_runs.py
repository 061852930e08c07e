#!/usr/bin/env python3
"""Same samples before and after a change: record every scenario in-process, compare exactly.

    python benchmarks/compare_runs.py --save DIR     # on the old checkout (env sourced)
    python benchmarks/compare_runs.py --check DIR    # on the new one: exit 1 on any difference

Runs every shipped scenario (config/*.yaml) and every fault scenario (config/faults/*.yaml) at
its own duration and seed, with the compiled block loop, and the short ones also sample by
sample through the cores' ``step`` methods (the nodes' path). Saves every recorded signal, the
weight snapshots, the events and the run's stats; ``--check`` compares them bit for bit
(``np.array_equal`` on the float64 arrays, equality of the events and stats as JSON).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.scenarios import config_dir, load_scenario

#: Scenarios also run sample by sample (the per-sample path is ~10x slower).
PER_SAMPLE_S = 5.0


def cases():
    d = config_dir()
    for p in sorted(d.glob("*.yaml")) + sorted((d / "faults").glob("*.yaml")):
        scn = load_scenario(str(p))
        yield p.stem, scn, False
        if scn.duration_s <= PER_SAMPLE_S:
            yield p.stem + ".per-sample", scn, True


def record(scn, per_sample):
    res = run_inprocess(scn, per_sample=per_sample)
    arrays = {f"signal:{k}": np.asarray(v) for k, v in res.signals.items()}
    for topic, (ks, w) in res.weights.items():
        arrays[f"weights_k:{topic}"] = np.asarray(ks)
        arrays[f"weights:{topic}"] = np.asarray(w)
    meta = json.dumps({"events": res.events, "stats": res.stats}, sort_keys=True, default=repr)
    return arrays, meta


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path)
    g.add_argument("--check", type=Path)
    a = ap.parse_args()
    bad = 0
    for name, scn, per_sample in cases():
        arrays, meta = record(scn, per_sample)
        if a.save:
            a.save.mkdir(parents=True, exist_ok=True)
            np.savez(a.save / f"{name}.npz", **arrays)
            (a.save / f"{name}.json").write_text(meta)
            print(f"saved {name}: {len(arrays)} arrays")
            continue
        ref = np.load(a.check / f"{name}.npz")
        diffs = [k for k in sorted(set(ref.files) | set(arrays))
                 if k not in ref.files or k not in arrays
                 or not np.array_equal(ref[k], arrays[k])]
        if (a.check / f"{name}.json").read_text() != meta:
            diffs.append("events/stats")
        bad += bool(diffs)
        print(f"{name}: {'SAME' if not diffs else 'DIFFERENT: ' + ', '.join(diffs)}"
              f" ({len(arrays)} arrays)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
