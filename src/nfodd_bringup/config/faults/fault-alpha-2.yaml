# Fault: the inverse controller's NLMS step at the top of its declared range (alpha 2.0).
# Without the plant-side supervisor the loop runs away at 2.5 s: 18 052 contact samples after
# take-off, drive stuck at +-30 000 nm. With it: retract on the saturated drive, no contact.
# The metrics follow the controller's mode (flying_height here), not the scenario's name; the
# files live in config/faults/ (not a shipped paper experiment).
/**:
  ros__parameters:
    scenario: flying-height-fault-alpha-2
    seed: 1
    duration_s: 5.0
/nfodd/plant_sim:
  ros__parameters: {}
/nfodd/ldv_sensors:
  ros__parameters: {}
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
    controller_alpha: 2.0
