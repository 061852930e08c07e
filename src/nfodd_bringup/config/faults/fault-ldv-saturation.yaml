# Fault: the slider LDV's displacement output clips at 1000 nm (saturation).
# Before sensor validity: 17 508 contact samples after take-off. Now the LDV flags the clipped
# slider samples (/nfodd/ldv/validity), the AIC does not adapt on them and, past
# dropout_limit_samples in a row (0.064 s), switches itself off (a disable on
# /nfodd/aic/controller_guard): the head flies on the compensator loop, no contact, exit 4.
# The metrics follow the controller's mode (flying_height here), not the scenario's name; the
# files live in config/faults/ (not a shipped paper experiment).
/**:
  ros__parameters:
    scenario: flying-height-fault-ldv-saturation
    seed: 1
    duration_s: 5.0
/nfodd/plant_sim:
  ros__parameters: {}
/nfodd/ldv_sensors:
  ros__parameters:
    slider_displacement_range_nm: 1000.0
/nfodd/adaptive_modeler:
  ros__parameters: {}
/nfodd/inverse_controller:
  ros__parameters:
    harmonic_orders: 6
    # The AIC divergence guard off: the LDV validity limit switches the AIC off all the same
    # (it does not depend on the divergence guard).
    guard_enabled: false
    mode: flying_height
    setpoint_nm: 1650.0
    identification_end_s: 2.0
    control_start_s: 2.5
