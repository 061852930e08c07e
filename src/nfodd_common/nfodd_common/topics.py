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
Topic and service names of the NFODD graph, with their units (one source of truth).

Every per-sample signal is its own ``std_msgs/msg/Float64`` topic carrying exactly one
message per 100 us sample, in sample order. The n-th message on a per-sample topic is
sample n (t = n x 100 us); no header is needed and none is sent.

Sign convention (REP 103 style, z up): displacements are positive away from the disk
platter's rest plane, towards the slider; flying height is slider minus disk.
"""

NAMESPACE = "/nfodd"

# --- per-sample Float64 topics: (name, unit, publisher, what) -------------------------
PLANT_DISK_NM = "/nfodd/plant/disk_displacement_nm"
PLANT_SLIDER_NM = "/nfodd/plant/slider_displacement_nm"
PLANT_FLYING_HEIGHT_NM = "/nfodd/plant/flying_height_nm"
SPINDLE_INDEX = "/nfodd/spindle/index"
LDV_DISK_NM = "/nfodd/ldv/disk_displacement_nm"
LDV_SLIDER_NM = "/nfodd/ldv/slider_displacement_nm"
LDV_FLYING_HEIGHT_NM = "/nfodd/ldv/flying_height_nm"
PZT_DRIVE = "/nfodd/pzt/drive"
AIC_COMMAND_NM = "/nfodd/aic/command_nm"
AIC_SYSTEM_ERROR_NM = "/nfodd/aic/system_error_nm"
AIC_MODEL_ERROR_NM = "/nfodd/aic/model_error_nm"
#: Plant-side safety supervisor state per sample, as a Float64 code (table:
#: nfodd_plant_sim.supervisor.STATE_CODES: 0 ok, 1 degraded, 2 retracting, 3 parked, 4 contact,
#: 5 reloading). Published by plant_sim (one per sample, the state after sample k), recorded like
#: the others; the adaptive modeler and the inverse controller read it.
PLANT_SUPERVISOR_STATE = "/nfodd/plant/supervisor_state"
#: A supervisor code at or above this: the supervisor, not the controller, set the applied drive
#: of the sample (retracting, parked, contact, reloading), so the AIC does not adapt on it.
SUPERVISOR_DRIVE_OVERRIDDEN_CODE = 2.0
#: Per-sample validity of the two LDV beams, a bit mask carried as Float64 (0.0 = both valid):
#: bit 0 disk beam dropout (signal lost), bit 1 disk beam clipped (out of range), bit 2 slider
#: beam dropout, bit 3 slider beam clipped. Published by ldv_sensors (sensor validity).
LDV_VALIDITY = "/nfodd/ldv/validity"
LDV_DISK_DROPOUT, LDV_DISK_CLIPPED, LDV_SLIDER_DROPOUT, LDV_SLIDER_CLIPPED = 1, 2, 4, 8
#: The bits that make a sample useless to the modeler (its measured slider is bad).
LDV_SLIDER_INVALID = LDV_SLIDER_DROPOUT | LDV_SLIDER_CLIPPED

#: Ordered table of the per-sample topics: name -> (unit, publishing node, description).
PER_SAMPLE_TOPICS = {
    PLANT_DISK_NM: ("nm", "plant_sim", "true disk surface displacement under the beam spot"),
    PLANT_SLIDER_NM: ("nm", "plant_sim", "true slider (pickup head) displacement"),
    PLANT_FLYING_HEIGHT_NM: ("nm", "plant_sim",
                             "true flying height, slider minus disk; <= 0 is contact"),
    SPINDLE_INDEX: ("1", "plant_sim",
                    "spindle index pulse: 1.0 on the sample of the once-per-revolution mark, "
                    "else 0.0"),
    LDV_DISK_NM: ("nm", "ldv_sensors", "disk displacement measured by LDV beam 2"),
    LDV_SLIDER_NM: ("nm", "ldv_sensors", "slider displacement measured by LDV beam 1"),
    LDV_FLYING_HEIGHT_NM: ("nm", "ldv_sensors", "measured flying height, beam 1 minus beam 2"),
    PZT_DRIVE: ("nm", "inverse_controller",
                "drive to the compensated PZT head loop (commanded bender displacement, nm)"),
    AIC_COMMAND_NM: ("nm", "inverse_controller",
                     "AIC command input x(k): desired slider displacement, led by the "
                     "reference delay"),
    AIC_SYSTEM_ERROR_NM: ("nm", "inverse_controller",
                          "system error e_s(k) = M x(k) - d(k) (fig. 4)"),
    AIC_MODEL_ERROR_NM: ("nm", "adaptive_modeler",
                         "modelling error e(k) = d(k) - y_hat(k) (eq. 10)"),
    LDV_VALIDITY: ("1", "ldv_sensors",
                   "LDV validity bit mask: 0 both beams valid; 1 disk dropout, 2 disk clipped, "
                   "4 slider dropout, 8 slider clipped"),
    PLANT_SUPERVISOR_STATE: ("1", "plant_sim",
                             "safety supervisor state code after sample k: 0 ok, 1 degraded, "
                             "2 retracting, 3 parked, 4 contact, 5 reloading"),
}

# --- low-rate and event topics --------------------------------------------------------
MODEL_WEIGHTS = "/nfodd/aic/model_weights"  # nfodd_interfaces/msg/FilterWeights
CONTROLLER_WEIGHTS = "/nfodd/aic/controller_weights"  # nfodd_interfaces/msg/FilterWeights
#: The inverse controller's model copy (nfodd_interfaces/msg/FilterWeights, sample_index = the
#: resume sample), published at each resume of a live session; latched (the last one): a
#: restarted adaptive_modeler starts from it instead of from zero (all zero: no copy).
MODEL_COPY = "/nfodd/aic/model_copy"
FLYING_HEIGHT_SETPOINT = "/nfodd/flying_height_setpoint"  # std_msgs/msg/Float64, nm (input)
#: The setpoint the controller accepted (topic, service or parameter; refused ones are not
#: here), nfodd_interfaces/msg/Setpoint: once at the start and once per accepted change, with
#: the first sample it applies to. Latched (transient local, the last SETPOINT_HISTORY kept), so
#: a recorder that joins late knows the setpoint in force. Published by inverse_controller.
ACCEPTED_SETPOINT = "/nfodd/aic/setpoint"
#: The controller's control_enabled state, nfodd_interfaces/msg/ControlEnabled: once at the
#: start and once per change (service or parameter), with its sample; latched like the above.
CONTROL_ENABLED = "/nfodd/aic/control_enabled"
#: The divergence guards' actions (nfodd_aic.guard: freeze and fall back to the last good
#: weights, recovered, disable = the adaptive loop off), nfodd_interfaces/msg/GuardEvent: once
#: at the start (action "initial") and once per action, with its sample and reason; latched like
#: the above. AIC_CONTROLLER_GUARD is the inverse controller's (a disable there leaves the head
#: to the compensator loop: a degraded run), AIC_MODEL_GUARD the adaptive modeler's.
AIC_CONTROLLER_GUARD = "/nfodd/aic/controller_guard"
AIC_MODEL_GUARD = "/nfodd/aic/model_guard"
#: Live status for a person watching, nfodd_interfaces/msg/Status, ~STATUS_RATE_HZ (wall clock):
#: flying height mean and peak-to-peak over the last revolution, setpoint, phase, model error.
STATUS = "/nfodd/status"
STATUS_RATE_HZ = 10.0
#: Latched history depth of the event topics above (bounded in a long live run).
SETPOINT_HISTORY = 100
FLOW_CREDIT = "/nfodd/flow/recorder_progress"  # std_msgs/msg/UInt64, samples recorded
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"

# --- services ---------------------------------------------------------------------------
SET_FLYING_HEIGHT = "/nfodd/set_flying_height"  # nfodd_interfaces/srv/SetFlyingHeight
START_IDENTIFICATION = "/nfodd/aic/start_identification"  # std_srvs/srv/Trigger
STOP_IDENTIFICATION = "/nfodd/aic/stop_identification"  # std_srvs/srv/Trigger
ENABLE_CONTROL = "/nfodd/aic/enable_control"  # std_srvs/srv/SetBool
RESET_MODEL = "/nfodd/aic/reset_model"  # std_srvs/srv/Trigger
RESET_CONTROLLER = "/nfodd/aic/reset_controller"  # std_srvs/srv/Trigger

FLOAT64_TYPE = "std_msgs/msg/Float64"
FILTER_WEIGHTS_TYPE = "nfodd_interfaces/msg/FilterWeights"
SETPOINT_TYPE = "nfodd_interfaces/msg/Setpoint"
CONTROL_ENABLED_TYPE = "nfodd_interfaces/msg/ControlEnabled"
STATUS_TYPE = "nfodd_interfaces/msg/Status"
GUARD_EVENT_TYPE = "nfodd_interfaces/msg/GuardEvent"
#: The event topics a run's bag holds besides the per-sample ones: topic -> message type.
EVENT_TOPICS = {ACCEPTED_SETPOINT: SETPOINT_TYPE, CONTROL_ENABLED: CONTROL_ENABLED_TYPE,
                AIC_CONTROLLER_GUARD: GUARD_EVENT_TYPE, AIC_MODEL_GUARD: GUARD_EVENT_TYPE}

# --- who subscribes to what (the graph's nodes wait for these before publishing) ---------
RECORDER = "recorder"
#: topic -> nodes that must be subscribed before its publisher sends (recorder included).
EXPECTED_SUBSCRIBERS = {
    PLANT_DISK_NM: ("ldv_sensors", RECORDER),
    PLANT_SLIDER_NM: ("ldv_sensors", RECORDER),
    PLANT_FLYING_HEIGHT_NM: (RECORDER,),
    SPINDLE_INDEX: ("inverse_controller", RECORDER),
    LDV_DISK_NM: ("inverse_controller", RECORDER),
    LDV_SLIDER_NM: ("adaptive_modeler", "inverse_controller", RECORDER),
    LDV_FLYING_HEIGHT_NM: (RECORDER,),
    PZT_DRIVE: ("plant_sim", "adaptive_modeler", RECORDER),
    AIC_COMMAND_NM: (RECORDER,),
    AIC_SYSTEM_ERROR_NM: (RECORDER,),
    AIC_MODEL_ERROR_NM: (RECORDER,),
    LDV_VALIDITY: ("adaptive_modeler", "inverse_controller", RECORDER),
    PLANT_SUPERVISOR_STATE: ("adaptive_modeler", "inverse_controller", RECORDER),
    MODEL_WEIGHTS: ("inverse_controller", RECORDER),
    CONTROLLER_WEIGHTS: (RECORDER,),
    # ACCEPTED_SETPOINT, CONTROL_ENABLED, AIC_*_GUARD: latched, nobody need be waited for
}


def expected_subscribers(topic: str, require_recorder: bool = True) -> tuple:
    """Return the nodes a publisher of ``topic`` waits for (the recorder only if required)."""
    subs = EXPECTED_SUBSCRIBERS.get(topic, ())
    return subs if require_recorder else tuple(s for s in subs if s != RECORDER)
