# Paper section 4.1, figure 8: hysteresis loop of a 5 um stroke with and without AIC.
# The head is on the bench (disk stopped, no air bearing) and driven with its loop open: the
# compensated loop of eq. 3 would itself hide the bender's hysteresis (docs/plant.md).
# Identification 0-2 s, open-loop 1 Hz sine 2-5 s, AIC tracking the same sine from 5 s.
/**:
  ros__parameters:
    scenario: hysteresis-5um
    seed: 1
    duration_s: 14.0
/nfodd/plant_sim:
  ros__parameters:
    head_loop: open
    spinup_profile: none
    disk_deformation_pp_um: 0.0
    nonrepeatable_pp_frac: 0.0
    air_bearing_enabled: false
/nfodd/ldv_sensors:
  ros__parameters:
    adc_full_scale_nm: 10000.0
    displacement_range_nm: 20000.0
/nfodd/adaptive_modeler:
  ros__parameters: {}
/nfodd/inverse_controller:
  ros__parameters:
    mode: hysteresis
    # the inverse of the open head loop converges to |W_c| ~ 1.0 (50 um) and 0.74 (5 um),
    # measured with the guard off: the guard's settling floor sits above that
    guard_weight_floor: 2.0
    # NLMS regulariser scaled with the stroke squared: (5/50)^2 x the paper's gamma = 1 um^2.
    # gamma = 1 is not small against the filtered regressor's energy near the sine's zero
    # crossings (median 2 um^2 here, 1500 um^2 at 50 um), where the update trains the loop's
    # quadrature (phase-lead) mode: that mode's time constant is 6.0 s with gamma = 1 and
    # 1.9 s with 0.01 (50 um loop: 1.5 s), and the loop was still closing at 14 s (1.8 %).
    # docs/tracking-floor.md, part 2; controller_gamma: 1.0 is the paper's variant.
    controller_gamma: 0.01
    hysteresis_amplitude_nm: 2500.0
    hysteresis_frequency_hz: 1.0
    training_rms_nm: 500.0
    identification_end_s: 2.0
    open_loop_start_s: 2.0
    open_loop_end_s: 5.0
    control_start_s: 5.0
