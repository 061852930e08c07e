# Setpoint steps across the declared range (100-3000 nm) under AIC control: flying-height-1650's
# schedule (identification 0-2 s, AIC on at 6 s), then timed setpoint steps up and down.
# setpoint_schedule is [time_s, setpoint_nm] pairs, written flat (t0, sp0, t1, sp1, ...) so the
# file stays a ROS 2 parameter file (a double array); nested pairs [[7.0, 3000.0], ...] are
# taken by nfodd as well. A step reaches the command as a ramp (setpoint_rate_nm_per_s) that
# the bias channel follows. To fly 150 nm the plant supervisor's near-contact band is
# lowered to 50-100 nm (min_flying_height_nm + guard_margin_nm; defaults 100 + 100) and the
# controller's setpoint_floor_nm with it: a setpoint whose ripple would reach the band is
# refused, never accepted and retracted.
/**:
  ros__parameters:
    scenario: setpoint-steps
    seed: 1
    duration_s: 14.0
/nfodd/plant_sim:
  ros__parameters:
    min_flying_height_nm: 50.0
    guard_margin_nm: 50.0
/nfodd/ldv_sensors:
  ros__parameters: {}
/nfodd/adaptive_modeler:
  ros__parameters: {}
/nfodd/inverse_controller:
  ros__parameters:
    harmonic_orders: 6
    harmonic_gain_estimate: data
    mode: flying_height
    setpoint_nm: 1650.0
    identification_end_s: 2.0
    control_start_s: 6.0
    setpoint_floor_nm: 100.0
    # the bias channel's step normalised (the same rate at every height; default 1 um: ~10x
    # slower near the disk, where the air bearing's gain is low)
    dc_reference_um: 10.0
    setpoint_schedule: [7.0, 3000.0, 8.2, 150.0, 9.4, 2200.0, 10.6, 300.0, 11.8, 900.0,
                        13.0, 1650.0]
