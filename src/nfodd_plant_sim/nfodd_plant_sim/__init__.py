"""
NFODD plant physics: numba-compiled per-sample kernels over named numpy state.

Head G_p and compensator C_p, PZT hysteresis, disk runout/spin-up/index, air bearing, and
the composed PlantSim.

The public names of :mod:`nfodd_plant_sim.plant` are re-exported lazily (PEP 562) so that
``python -m nfodd_plant_sim.head_analysis`` / ``.plant_report`` run without a double import.
"""

_PLANT_NAMES = ("PlantConfig", "PlantSample", "PlantSim", "plant_config_from_mapping",
                "plant_config_to_mapping")

__all__ = list(_PLANT_NAMES)


def __getattr__(name):
    if name in _PLANT_NAMES:
        from . import plant
        return getattr(plant, name)
    raise AttributeError(f"module 'nfodd_plant_sim' has no attribute {name!r}")
