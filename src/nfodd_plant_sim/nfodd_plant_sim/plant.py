"""
The plant: compensated PZT head loop + hysteresis + disk + air-bearing slider.

Sample contract (docs/architecture.md): ``PlantSim.step(drive_nm)`` returns the values at
t_k, before drive_nm acts; drive_nm is then held (ZOH) over [t_k, t_k+1) while the state
advances, so drive(k) first shows in sample k+1.

``python -m nfodd_plant_sim.plant`` (or ``plant.report()``) prints the experiment numbers
quoted in docs/plant.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple, Optional, Sequence

import numpy as np

from nfodd_common.constants import SAMPLE_PERIOD_S
from nfodd_common.kernels import njit, pack_arrays, packed_field, view1, view2
from nfodd_common.params import ConfigError, from_mapping, to_mapping

from .air_bearing import AirBearingConfig, AirBearingSlider, slider_advance, speed_factor
from .disk import Disk, DiskConfig, disk_step
from .head import HeadConfig, HeadLoop, head_dc_gain_um_per_v, head_step
from .hysteresis import HysteresisConfig, PrandtlIshlinskii
from .supervisor import FaultConfig, Supervisor, SupervisorConfig, supervisor_quiet_step


_new_tuple = tuple.__new__

#: A flight must last this long to count as the take-off (one revolution at ~100 rad/s).
TAKEOFF_MIN_FLIGHT_S = 0.01


class PlantSample(NamedTuple):
    disk_nm: float            #: disk surface under the spot at t_k (z up, 0 = stopped disk)
    slider_nm: float          #: true slider position at t_k (same zero)
    flying_height_nm: float   #: slider - disk; <= 0 is contact
    spindle_index: float      #: 1.0 on the sample at/after theta crosses a multiple of 2 pi
    contact: bool             #: h <= 0 at t_k or on any integration sub-step of [t_k-1, t_k)
    head_nm: float            #: bender (G_p output) displacement at t_k
    pzt_voltage_v: float      #: PZT voltage held over [t_k-1, t_k) (C_p output, before hysteresis)
    supervisor_state: float = 0.0  #: supervisor state code after sample k (supervisor.STATE_CODES)


@dataclass
class PlantConfig:
    head: HeadConfig = field(default_factory=HeadConfig)
    hysteresis: HysteresisConfig = field(default_factory=HysteresisConfig)
    disk: DiskConfig = field(default_factory=DiskConfig)
    air_bearing: AirBearingConfig = field(default_factory=AirBearingConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    @classmethod
    def from_mapping(cls, values: Optional[Mapping[str, Any]] = None) -> "PlantConfig":
        return plant_config_from_mapping(values)


_SECTIONS = {"head": HeadConfig, "hysteresis": HysteresisConfig, "disk": DiskConfig,
             "air_bearing": AirBearingConfig, "supervisor": SupervisorConfig,
             "faults": FaultConfig}

#: flat field name -> section; field names are unique across sections so YAML can be flat
FIELD_SECTION: dict[str, str] = {}
for _sec, _typ in _SECTIONS.items():
    for _f in dataclasses.fields(_typ):
        if _f.name in FIELD_SECTION:
            raise RuntimeError(f"duplicate plant parameter name {_f.name}")
        FIELD_SECTION[_f.name] = _sec


def plant_config_from_mapping(values: Optional[Mapping[str, Any]] = None) -> PlantConfig:
    """
    Build a PlantConfig from overrides.

    Keys may be flat field names (``spinup_time_s``), dotted (``disk.spinup_time_s``) or a
    nested mapping per section (``{"disk": {...}}``). Every value is validated against its
    field's type and range (nfodd_common.params).
    """
    per: dict[str, dict] = {s: {} for s in _SECTIONS}
    for key, val in dict(values or {}).items():
        if key in _SECTIONS and isinstance(val, Mapping):
            for k2, v2 in val.items():
                if FIELD_SECTION.get(k2) != key:
                    raise ConfigError(f"plant: unknown parameter '{key}.{k2}'")
                per[key][k2] = v2
            continue
        name = key.split(".", 1)[1] if "." in key else key
        sec = FIELD_SECTION.get(name)
        if sec is None or ("." in key and key.split(".", 1)[0] != sec):
            raise ConfigError(f"plant: unknown parameter '{key}' "
                              f"(known: {', '.join(sorted(FIELD_SECTION))})")
        per[sec][name] = val
    return PlantConfig(**{s: from_mapping(t, per[s]) for s, t in _SECTIONS.items()})


def plant_config_to_mapping(cfg: PlantConfig) -> dict:
    """Flat dict of every plant parameter (the inverse of plant_config_from_mapping)."""
    out = {}
    for s in _SECTIONS:
        out.update(to_mapping(getattr(cfg, s)))
    return out


@njit
def plant_advance(closed, olg, csec, gba, gs, hw0, hrw, hz, sp, sst, dprm, dharm, dbuf, dst,
                  pst, k_disk, drive_um):
    """
    Advance the plant over [t_k, t_k+1) with the drive of sample k (one call per sample).

    Head loop (:func:`head_step`), slider (:func:`slider_advance`) and the disk sample
    ``k_disk`` two samples ahead (:func:`disk_step`). ``pst`` holds the disk samples k and
    k+1 as (disk_um, omega, theta, index, speed factor) x 2; on return they are k+1 and k+2.
    Returns (v(k), touched, disk_um, omega, theta, index, slider_m, head_um), the last six
    of sample k+1.
    """
    y_um = gs[0]
    v = head_step(closed, olg, csec, gba, gs, hw0, hrw, hz, drive_um)
    touched = slider_advance(sp, sst, y_um, gs[0], pst[0], pst[5], pst[4], pst[9])
    for i in range(5):
        pst[i] = pst[i + 5]
    dn, wn, thn, idxn = disk_step(dprm, dharm, dbuf, dst, k_disk)
    pst[5] = dn
    pst[6] = wn
    pst[7] = thn
    pst[8] = idxn
    pst[9] = speed_factor(sp, wn)
    return v, touched, pst[0], pst[1], pst[2], pst[3], sst[0], gs[0]


#: Index of each array in the plant's packed buffer (:meth:`PlantSim._pack`).
(A_CSEC, A_GBA, A_GS, A_HRW, A_HZ, A_SLP, A_SLS, A_DPRM, A_DHARM, A_DBUF, A_DST, A_PST,
 A_SUP, A_SUPP, A_BOOK, A_CONST) = range(16)
#: Layout of the plant's packed constants (A_CONST: the arguments that never change in a run);
#: P_LOSS_K: the first sample of the injected drive-loss fault (-1: none).
(P_CLOSED, P_OLG, P_HW0, P_BEARING, P_TS, P_TAKEOFF_N, P_LOSS_K) = range(7)
#: Layout of the plant's own packed state: the disk sample, slider position (m) and head
#: displacement (um) of the next step, whether the last step touched, the contact
#: bookkeeping (NaN: a time not reached yet; -1: no flight started), the next sample k, the
#: disk's omega and theta of the last sample and the PZT voltage held over [t_k-1, t_k).
(B_D, B_W, B_TH, B_IDX, B_Z, B_Y, B_TOUCHED, B_CONTACT_SAMPLES, B_CONTACT_EVENTS,
 B_FIRST_CONTACT, B_TAKEOFF, B_FIRST_TOUCHDOWN, B_WAS_CONTACT, B_FLIGHT_START,
 B_AFTER_TAKEOFF, B_K, B_OMEGA, B_THETA, B_V) = range(19)
#: What :func:`plant_fast` did: declined (nothing changed), the whole sample, or its first
#: half (the supervisor's sample is not a quiet one: :meth:`PlantSim.finish_step` ends it).
PLANT_DECLINED, PLANT_DONE, PLANT_HALF = 0, 1, 2


@njit
def plant_advance_packed(A, closed, olg, hw0, k_disk, drive_um):
    """
    :func:`plant_advance` on the arrays packed in ``A`` (:meth:`PlantSim._pack`).

    Keeps the next sample's disk, slider and head values in the bookkeeping array; returns
    the voltage v(k).
    """
    B = view1(A, A_BOOK)
    v, touched, d, w, th, idx, z, y = plant_advance(
        closed, olg, view2(A, A_CSEC), view2(A, A_GBA), view1(A, A_GS), hw0, view2(A, A_HRW),
        view1(A, A_HZ), view1(A, A_SLP), view1(A, A_SLS), view1(A, A_DPRM),
        view2(A, A_DHARM), view1(A, A_DBUF), view1(A, A_DST), view1(A, A_PST), k_disk,
        drive_um)
    B[B_D] = d
    B[B_W] = w
    B[B_TH] = th
    B[B_IDX] = idx
    B[B_Z] = z
    B[B_Y] = y
    B[B_TOUCHED] = 1.0 if touched else 0.0
    return v


@njit
def plant_sample_packed(A, k, k_disk, drive_nm, quiet_ok, sup_code):
    """
    Run sample k of :meth:`PlantSim.step` as far as it can without Python.

    The run's constants (head loop, hysteresis w0, air bearing on, sample period, take-off
    samples) are read from A_CONST (P_*), not passed: each argument costs its conversion.

    Its values at t_k, the contact bookkeeping and, if the supervisor's sample is a quiet
    one (:func:`supervisor_quiet_step`, tried if ``quiet_ok``), the advance over
    [t_k, t_k+1).

    Returns (advanced, v(k) or NaN, disk_nm, slider_nm, flying_height_nm, spindle_index,
    contact, head_nm, omega, theta). Not advanced: the caller runs the supervisor in Python,
    then :func:`plant_advance_packed`.

    numba compiles :func:`supervisor_quiet_step` into this kernel, and its cache (keyed on this
    file) does not see a change of supervisor.py: after one, delete the install's ``*.nbi`` /
    ``*.nbc`` (or change this file) before the warm-up, or the old supervisor runs here.
    """
    pk = view1(A, A_CONST)
    closed, olg, hw0 = pk[P_CLOSED] != 0.0, pk[P_OLG], pk[P_HW0]
    bearing, ts, takeoff_n = pk[P_BEARING] != 0.0, pk[P_TS], int(pk[P_TAKEOFF_N])
    B = view1(A, A_BOOK)
    z_nm = B[B_Z] * 1e9
    d_nm = B[B_D] * 1e3
    h_nm = z_nm - d_nm
    contact = bearing and (B[B_TOUCHED] != 0.0 or h_nm <= 0.0)
    if contact:
        B[B_CONTACT_SAMPLES] += 1.0
        t = k * ts
        if B[B_WAS_CONTACT] == 0.0:
            B[B_CONTACT_EVENTS] += 1.0
            if not math.isnan(B[B_TAKEOFF]) and math.isnan(B[B_FIRST_TOUCHDOWN]):
                B[B_FIRST_TOUCHDOWN] = t
        if math.isnan(B[B_FIRST_CONTACT]):
            B[B_FIRST_CONTACT] = t
        if not math.isnan(B[B_TAKEOFF]):
            B[B_AFTER_TAKEOFF] += 1.0
    else:
        if B[B_WAS_CONTACT] != 0.0:
            B[B_FLIGHT_START] = k
        # take-off = start of the first flight that lasts TAKEOFF_MIN_FLIGHT_S (a lift-off
        # recaptured by the meniscus within a few samples is a skid, not a take-off)
        if math.isnan(B[B_TAKEOFF]) and B[B_FLIGHT_START] >= 0.0 and \
                k - int(B[B_FLIGHT_START]) + 1 >= takeoff_n:
            B[B_TAKEOFF] = int(B[B_FLIGHT_START]) * ts
    B[B_WAS_CONTACT] = 1.0 if contact else 0.0
    idx, w, th, y_nm = B[B_IDX], B[B_W], B[B_TH], B[B_Y] * 1e3
    u = math.nan
    if quiet_ok:
        u = supervisor_quiet_step(view1(A, A_SUP), view1(A, A_SUPP), k, drive_nm, h_nm, bearing,
                                  contact, sup_code)
    v = math.nan
    if u == u:
        v = plant_advance_packed(A, closed, olg, hw0, k_disk, u * 1e-3)
    return u == u, v, d_nm, z_nm, h_nm, idx, contact, y_nm, w, th


@njit
def plant_fast(A, drive_nm, quiet_ok, sup_code):
    """
    Run the common sample of :meth:`PlantSim.step` compiled, or decline it with no side effect.

    Declines (PLANT_DECLINED) when the sample needs Python before the kernel: the drive-loss
    fault, a refill of the disk's flutter block, or no quiet supervisor sample possible
    (``quiet_ok`` False: supervisor off or latched). Else runs :func:`plant_sample_packed`:
    PLANT_DONE with the sample complete, or PLANT_HALF when the supervisor's sample was not a
    quiet one (the contact bookkeeping is done; :meth:`PlantSim.finish_step` runs the rest).
    Returns (status, disk_nm, slider_nm, flying_height_nm, spindle_index, contact, head_nm,
    the voltage held over [t_k-1, t_k), omega, theta).
    """
    pk = view1(A, A_CONST)
    B = view1(A, A_BOOK)
    dst = view1(A, A_DST)
    k = int(B[B_K])
    kd = int(dst[1])
    loss = pk[P_LOSS_K]
    if not quiet_ok or (loss >= 0.0 and loss <= k) or kd % view1(A, A_DBUF).size == 0:
        return PLANT_DECLINED, 0.0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0
    dst[1] = kd + 1
    adv, v, d_nm, z_nm, h_nm, idx, contact, y_nm, w, th = plant_sample_packed(
        A, k, kd, drive_nm, True, sup_code)
    v_prev = B[B_V]
    if not adv:
        return PLANT_HALF, d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, w, th
    B[B_OMEGA] = w
    B[B_THETA] = th
    B[B_V] = v
    B[B_K] = k + 1
    return PLANT_DONE, d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, w, th


class PlantSim:
    """
    Per-sample plant. Deterministic for a given (config, seed).

    A sample is one compiled call (:func:`plant_fast`) on one buffer holding the components'
    arrays, the supervisor's state and the contact bookkeeping; a sample on which the
    supervisor acts (a transition, a limit, a missing drive) runs the supervisor's Python step
    between the kernel's two halves (:meth:`finish_step`), and a sample the compiled call
    declines (a flutter block refill, the drive-loss fault) runs :meth:`_python_step`.
    """

    contact_samples = packed_field("_B", B_CONTACT_SAMPLES, int)
    contact_events = packed_field("_B", B_CONTACT_EVENTS, int)
    first_contact_time_s = packed_field("_B", B_FIRST_CONTACT, float, math.nan)
    takeoff_time_s = packed_field("_B", B_TAKEOFF, float, math.nan)
    first_touchdown_time_s = packed_field("_B", B_FIRST_TOUCHDOWN, float, math.nan)
    contact_samples_after_takeoff = packed_field("_B", B_AFTER_TAKEOFF, int)
    _was_contact = packed_field("_B", B_WAS_CONTACT, bool)
    _flight_start = packed_field("_B", B_FLIGHT_START, int, -1.0)
    _touched = packed_field("_B", B_TOUCHED, bool)
    k = packed_field("_B", B_K, int, doc="index of the next sample")
    omega_rad_s = packed_field("_B", B_OMEGA, float, doc="spindle speed at the last sample")
    theta_rad = packed_field("_B", B_THETA, float, doc="disk angle at the last sample")
    voltage_v = packed_field("_B", B_V, float, doc="PZT voltage held over [t_k-1, t_k)")

    def __init__(self, config: Optional[PlantConfig] = None, seed: int = 0,
                 ts: float = SAMPLE_PERIOD_S):
        self.config = cfg = config if config is not None else PlantConfig()
        self.seed = seed
        self.ts = ts
        rng = np.random.default_rng(seed)
        self.disk = Disk(cfg.disk, rng, ts)
        # hysteresis calibrated on the voltage amplitude that gives the reference loop
        # through G_p's DC gain (the PI secant gain is 1 there)
        self.gain_um_per_v = head_dc_gain_um_per_v()
        ref_amp_v = 0.5 * cfg.hysteresis.reference_pp_um / self.gain_um_per_v
        self.hysteresis = PrandtlIshlinskii.calibrated(cfg.hysteresis, ref_amp_v)
        self.head = HeadLoop(cfg.head, self.hysteresis, ts)
        self.slider = AirBearingSlider(cfg.air_bearing, self.disk.omega_full, ts)
        self._bearing = cfg.air_bearing.air_bearing_enabled
        d, w, th, idx = self.disk.step()
        d1, w1, th1, idx1 = self.disk.step()
        self._pst = np.array([d, w, th, idx, self.slider.speed_factor(w),
                              d1, w1, th1, idx1, self.slider.speed_factor(w1)])
        self.slider.rest_on(d, 0.0)
        self._B = np.zeros(19)
        # disk sample, slider position (m) and head displacement (um) of the next step
        self._B[B_D:B_Y + 1] = (d, w, th, idx, self.slider.z, self.head.displacement_um())
        self._touched = False
        self.k = 0
        self.omega_rad_s = w
        self.theta_rad = th
        # contact bookkeeping (reported, never clipped)
        self.contact_samples = 0
        self.contact_events = 0
        self.first_contact_time_s: Optional[float] = None
        self.takeoff_time_s: Optional[float] = None
        self.first_touchdown_time_s: Optional[float] = None
        self._was_contact = False
        self._flight_start: Optional[int] = None
        self._takeoff_min_samples = int(round(TAKEOFF_MIN_FLIGHT_S / ts))
        self.contact_samples_after_takeoff = 0
        # drive electronics between the drive input and the head loop (supervisor.py)
        self.supervisor = Supervisor(cfg.supervisor, ts, gap_guard=self._bearing)
        loss = cfg.faults.drive_loss_sample(ts)
        self._drive_loss_k = loss if loss is not None else -1
        self._args = self._pack()

    def _pack(self) -> tuple:
        """Move the components' arrays into one buffer; return the kernel's leading arguments."""
        closed, olg, csec, gba, gs, hw0, hrw, hz = self.head.kernel_args()
        sl, dk = self.slider, self.disk
        sup = self.supervisor
        A, v = pack_arrays([csec, gba, gs, hrw, hz, sl.params, sl.state, dk.prm, dk.harm,
                            dk.buf, dk.st, self._pst, sup.S, sup.SP, self._B,
                            np.array([closed, olg, hw0, self._bearing, self.ts,
                                      self._takeoff_min_samples, self._drive_loss_k],
                                     dtype=float)])
        head, hyst = self.head, self.head._h
        head._c.sec, head._g.ba, head._g.s, hyst.rw, hyst.z = v[:5]
        sl.params, sl.state, dk.prm, dk.harm, dk.buf, dk.st, self._pst = v[5:12]
        sup.S, sup.SP, self._B = v[12:15]
        self._A = A
        return (A, closed, olg, hw0)

    def step(self, drive_nm: Optional[float]) -> PlantSample:
        sup = self.supervisor
        if drive_nm is not None and sup.enabled and not sup._latched:
            r = plant_fast(self._A, float(drive_nm), True, sup.code)
            if r[0] == PLANT_DONE:
                # (tuple.__new__: the NamedTuple without its Python-level constructor)
                return _new_tuple(PlantSample, (r[1], r[2], r[3], r[4], r[5], r[6], r[7],
                                                sup.code))
            if r[0] == PLANT_HALF:
                return self.finish_step(drive_nm, *r[1:])
        return self._python_step(drive_nm)

    def finish_step(self, drive_nm, d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, w, th
                    ) -> PlantSample:
        """Finish a sample :func:`plant_fast` left at PLANT_HALF: the supervisor, the advance."""
        k = self.k
        sup = self.supervisor
        u = sup._step(k, drive_nm, h_nm if self._bearing else None, contact)
        A, closed, olg, hw0 = self._args
        # drive(k) acts over [t_k, t_k+1)
        v = plant_advance_packed(A, closed, olg, hw0, self.disk.next_sample - 1, u * 1e-3)
        out = _new_tuple(PlantSample, (d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, sup.code))
        self.omega_rad_s, self.theta_rad = w, th
        self.voltage_v = v
        self.k = k + 1
        return out

    def _python_step(self, drive_nm: Optional[float]) -> PlantSample:
        """Run a sample :func:`plant_fast` declines (the reference of its compiled path)."""
        k = self.k
        if 0 <= self._drive_loss_k <= k:
            drive_nm = None  # injected fault: no valid drive from here on
        sup = self.supervisor
        # the flutter block drawn before the step that needs it (as Disk.step does)
        kd = self.disk.take_sample()
        A, closed, olg, hw0 = self._args
        quiet = sup.enabled and not sup._latched and drive_nm is not None
        adv, v, d_nm, z_nm, h_nm, idx, contact, y_nm, w, th = plant_sample_packed(
            A, k, kd, float(drive_nm) if quiet else 0.0, quiet, sup.code)
        if not adv:
            u = sup._step(k, drive_nm, h_nm if self._bearing else None, contact)
            # drive(k) acts over [t_k, t_k+1)
            v = plant_advance_packed(A, closed, olg, hw0, kd, u * 1e-3)
        out = _new_tuple(PlantSample, (d_nm, z_nm, h_nm, idx, contact, y_nm, self.voltage_v,
                                       sup.code))
        self.omega_rad_s, self.theta_rad = w, th
        self.voltage_v = v
        self.k = k + 1
        return out

    def run(self, drive_nm: Sequence[float]) -> dict:
        """Step through a whole drive sequence; dict of arrays, one entry per sample."""
        cols = {f: [] for f in PlantSample._fields}
        omega, theta = [], []
        k0 = self.k
        for x in drive_nm:
            smp = self.step(float(x))
            omega.append(self.omega_rad_s)
            theta.append(self.theta_rad)
            for f, v in zip(PlantSample._fields, smp):
                cols[f].append(v)
        out = {f: np.asarray(v, dtype=bool if f == "contact" else float) for f, v in cols.items()}
        out["omega_rad_s"] = np.asarray(omega, dtype=float)
        out["theta_rad"] = np.asarray(theta, dtype=float)
        out["t_s"] = (k0 + np.arange(len(out["disk_nm"]))) * self.ts
        return out

    def stats(self) -> dict:
        return {
            "contact_samples": self.contact_samples, "contact_events": self.contact_events,
            "first_contact_time_s": self.first_contact_time_s,
            "takeoff_time_s": self.takeoff_time_s,
            "first_touchdown_time_s": self.first_touchdown_time_s,
            "contact_samples_after_takeoff": self.contact_samples_after_takeoff,
            "supervisor_state": self.supervisor.state,  # details: self.supervisor.stats()
        }


# --- experiments quoted in docs/plant.md ----------------------------------------------------
def hysteresis_experiment(pp_um: float, overrides: Optional[Mapping[str, Any]] = None,
                          freq_hz: float = 1.0, cycles: int = 3, seed: int = 0) -> dict:
    """
    Drive a quasi-static sine of ``pp_um`` peak-to-peak and measure the loop width.

    The width is that of the slider (and bender) displacement against the drive over the
    last two cycles.
    """
    from .hysteresis import loop_width_pct
    ov = {"air_bearing_enabled": False, "disk_deformation_pp_um": 0.0,
          "nonrepeatable_pp_frac": 0.0}
    ov.update(overrides or {})
    sim = PlantSim(plant_config_from_mapping(ov), seed=seed)
    n_cyc = int(round(1.0 / (freq_hz * sim.ts)))
    k = np.arange(cycles * n_cyc)
    drive = 0.5 * pp_um * 1e3 * np.sin(2.0 * np.pi * freq_hz * k * sim.ts)
    r = sim.run(drive)
    # output of sample k+1 answers drive k (step contract): pair them
    x, ys, yh = drive[n_cyc:-1], r["slider_nm"][n_cyc + 1:], r["head_nm"][n_cyc + 1:]
    return {"slider_width_pct": loop_width_pct(x, ys), "head_width_pct": loop_width_pct(x, yh),
            "slider_pp_nm": float(np.ptp(ys)), "gain": float(np.ptp(ys) / np.ptp(x)),
            "max_abs_v": float(np.max(np.abs(r["pzt_voltage_v"])))}


def report() -> None:
    """Print the plant numbers quoted in docs/plant.md."""
    import time
    from .hysteresis import amplitude_for_output_pp, analytic_width_pct, output_pp
    sim = PlantSim()
    h = sim.hysteresis
    a50 = 25.0 / sim.gain_um_per_v
    a5 = amplitude_for_output_pp(h, 5.0 / sim.gain_um_per_v)
    print("PI: w0=%.4f, thresholds V=%s" % (h.w0, np.round(h.r, 4)))
    print("    weights=%s, max slope %.3f" % (np.round(h.w, 4), h.max_slope))
    print("PI alone: 50 um loop (A=%.3f V) width %.2f %%; 5 um loop (A=%.3f V, %.3f of A50) "
          "width %.2f %%; A50/10 gives %.2f um p-p with width %.2f %%" % (
              a50, analytic_width_pct(h, a50), a5, a5 / a50, analytic_width_pct(h, a5),
              output_pp(h, a50 / 10) * sim.gain_um_per_v, analytic_width_pct(h, a50 / 10)))
    for label, ov in (("open loop (bench)", {"head_loop": "open"}),
                      ("closed loop, corrected C_p (bench)",
                       {"head_loop": "closed", "compensator": "corrected"}),
                      ("closed loop, paper C_p (bench)",
                       {"head_loop": "closed", "compensator": "paper"})):
        for pp in (50.0, 5.0):
            res = hysteresis_experiment(pp, ov)
            print("%-36s %4.0f um: slider-vs-drive width %.3f %%, p-p %.0f nm, gain %.4f, "
                  "max|v| %.2f V" % (label, pp, res["slider_width_pct"], res["slider_pp_nm"],
                                     res["gain"], res["max_abs_v"]))
    # spin-up and free flight
    for seed in (0, 1, 2):
        s = PlantSim(seed=seed)
        t0 = time.perf_counter()
        r = s.run(np.zeros(25000))
        dt = (time.perf_counter() - t0) / 25000 * 1e6
        m = (r["t_s"] >= 2.0) & (r["t_s"] < 2.5)
        fh = r["flying_height_nm"][m]
        print("seed %d: take-off %.4f s, contacts %s; fh 2.0-2.5 s min/mean/max "
              "%.0f/%.0f/%.0f nm (p-p %.0f), disk p-p %.0f nm, slider p-p %.0f nm; "
              "%.1f us/sample" % (
                  seed, s.takeoff_time_s, s.stats(), fh.min(), fh.mean(), fh.max(), np.ptp(fh),
                  np.ptp(r["disk_nm"][m]), np.ptp(r["slider_nm"][m]), dt))
    # flying-height authority of the bender at full speed
    for loop in ("closed", "open"):
        cfg = {"spinup_profile": "none", "head_loop": loop}
        base = PlantSim(plant_config_from_mapping(cfg), seed=0)
        up = PlantSim(plant_config_from_mapping(cfg), seed=0)
        n = 10000
        rb = base.run(np.zeros(n))
        ru = up.run(np.full(n, 1000.0))
        m = slice(5000, n)
        print("authority (%s loop): +1000 nm drive -> mean head +%.0f nm, mean fh +%.0f nm, "
              "mean slider +%.0f nm" % (
                  loop, ru["head_nm"][m].mean() - rb["head_nm"][m].mean(),
                  ru["flying_height_nm"][m].mean() - rb["flying_height_nm"][m].mean(),
                  ru["slider_nm"][m].mean() - rb["slider_nm"][m].mean()))


if __name__ == "__main__":
    report()
