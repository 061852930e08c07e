# Paper section 4.4, case 2, figure 15: desired average flying height 800 nm.
# Spin-up and take-off, identification 0-2 s, free flight, AIC switched on at 6 s.
/**:
  ros__parameters:
    scenario: flying-height-800
    seed: 1
    duration_s: 10.0
/nfodd/plant_sim:
  ros__parameters: {}
/nfodd/ldv_sensors:
  ros__parameters: {}
/nfodd/adaptive_modeler:
  ros__parameters: {}
/nfodd/inverse_controller:
  ros__parameters:
    # Beyond the paper: spindle-synchronous channels for runout harmonics 1-6 beside the FIR
    # (docs/design.md, design notes); 0 runs the paper's FIR alone.
    harmonic_orders: 6
    # Each channel's plant response G_h estimated from the data (revolution pairs) with the
    # model copy as the prior (docs/design.md, design notes); model = the model copy's G_h alone.
    harmonic_gain_estimate: data
    mode: flying_height
    setpoint_nm: 800.0
    identification_end_s: 2.0
    control_start_s: 6.0
