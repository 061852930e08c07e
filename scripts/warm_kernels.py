"""
Compile every numba kernel of the cores once, into its cache next to the installed module.

Run by scripts/setup.sh after each colcon build (the build copies the sources, which makes the
cached code stale), so neither a node start, a run nor a test compiles. Each kernel is called
with the argument types the cores pass at run time; a kernel's whole body compiles on its first
call, so one short run of each core plus one call of each per-sample wrapper covers them.

    python scripts/warm_kernels.py        (with the environment of scripts/env.sh)
"""

import sys
import time

import numpy as np


def clear_caches() -> int:
    """
    Delete the numba cache files of the installed packages; return how many.

    numba checks a cached kernel against its own module's source only: a kernel whose callee in
    another module changed (e.g. nfodd_common.kernels) would load stale code. This runs once
    per build, so every kernel is compiled from the sources just installed.
    """
    import importlib.util
    from pathlib import Path
    n = 0
    for pkg in ("nfodd_common", "nfodd_plant_sim", "nfodd_sensors", "nfodd_aic", "nfodd_bringup"):
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            continue
        for d in spec.submodule_search_locations:
            for f in Path(d).rglob("__pycache__/*.nb[ic]"):
                f.unlink()
                n += 1
    return n


def main() -> int:
    t0 = time.perf_counter()
    clear_caches()
    from nfodd_aic.controller_kernels import model_copy_collapsed
    from nfodd_aic.guard import DivergenceGuard
    from nfodd_aic.preview import RevolutionPreview
    from nfodd_aic.modeler import _DcBlocker
    from nfodd_aic.nlms import LmsFilter, NlmsFilter, TapDelayLine
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.scenarios import SCENARIOS, load_scenario
    from nfodd_common.biquad import SosFilter
    from nfodd_plant_sim.air_bearing import AirBearingConfig, AirBearingSlider
    from nfodd_plant_sim.disk import Disk, DiskConfig
    from nfodd_plant_sim.head import DirectFormFilter, HeadConfig, HeadLoop
    from nfodd_plant_sim.hysteresis import PrandtlIshlinskii
    from nfodd_plant_sim.plant import PlantSim, plant_end_sample
    from nfodd_plant_sim.supervisor import Supervisor
    from nfodd_sensors.ldv import Ldv

    # the four cores as both backends run them: the in-process runner's compiled block loop
    # (run_block) and, per sample, the cores' step methods as the nodes call them (each tries
    # its compiled common sample first, then its Python path)
    for name in SCENARIOS:
        run_inprocess(load_scenario(name, duration_s=0.01))
        run_inprocess(load_scenario(name, duration_s=0.01), per_sample=True)
    # past the first flutter / noise block refills, through control (harmonic gains, model
    # copies, snapshots) and a controller reset: the Python paths' own kernel calls
    scn = load_scenario("flying-height-1650", duration_s=0.9)
    scn.params.setdefault("inverse_controller", {}).update(identification_end_s=0.2,
                                                           control_start_s=0.3)
    for per_sample in (False, True):
        run_inprocess(scn, per_sample=per_sample, commands=[(6000, "reset_controller", None)])
    plant = PlantSim()
    plant_end_sample(plant.packed, 2, 0.0, 0.0, 0.0)  # a supervisor sample's second half
    # the per-sample wrappers the cores' own tests and tools call
    SosFilter([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]]).step(1.0)
    PrandtlIshlinskii(1.0, [0.1], [0.5]).step(1.0)
    DirectFormFilter([0.0, 1.0], [1.0, -0.5]).step(1.0)
    HeadLoop(HeadConfig(), PrandtlIshlinskii(1.0, [0.1], [0.5])).step(0.1)
    slider = AirBearingSlider(AirBearingConfig(), 565.0)
    slider.advance(0.0, 0.1, 0.0, 0.1, slider.speed_factor(100.0), 0.2)
    disk = Disk(DiskConfig(), np.random.default_rng(0))
    disk.step()
    disk.omega_at(0.1), disk.theta_at(0.1), disk.runout_um(0.1)
    Ldv().step(1.0)
    tdl = TapDelayLine(4)
    X = tdl.push(1.0)
    for f in (NlmsFilter(4), LmsFilter(4)):
        f.predict(X), f.adapt(1.0, X), f.adapt(1.0, X, tdl.energy), f.update(1.0, X)
    _DcBlocker(1.0, 1e-4)(1.0)
    # the guard and the supervisor on their own (the cores call their kernels inside theirs)
    g = DivergenceGuard(settle_samples=1, baseline_samples=10, fast_samples=2, weight_ratio=10.0,
                        weight_floor=1.0, error_ratio=100.0, error_floor=1.0,
                        saturation_samples=5, recover_samples=10)
    g.observe_error(0.1)
    g.step(0, 0.5, 0.1, False)
    Supervisor().step(0, 0.0, 1000.0, False)
    model_copy_collapsed(np.ones(4), np.zeros(4), 0.5)  # the Python step's model-copy check
    pv = RevolutionPreview(2)
    for k in range(30):
        pv.push(k, 1.0, k % 10 == 0)
    pv.ahead(30), pv.predict(30), pv.angle(30)
    print(f"nfodd setup: numba kernels compiled/cached in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
