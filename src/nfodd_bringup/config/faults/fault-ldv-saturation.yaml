# Fault: the slider LDV's displacement output clips at 1000 nm (saturation).
# Without the plant-side supervisor: 17 508 contact samples after take-off. With it: retract on
# the limited drive, no contact.
# Scenario names start with "flying-height-" so that `nfodd run <file>` computes the
# flying-height metrics; files live in config/faults/ (not a shipped paper experiment).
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
    # The AIC divergence guard off: this file shows the plant-side supervisor as the last line
    # of defence (with the guard on, the default, the guard catches the divergence first).
    guard_enabled: false
    mode: flying_height
    setpoint_nm: 1650.0
    identification_end_s: 2.0
    control_start_s: 2.5
