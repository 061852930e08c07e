# Paper section 4.2, figures 9-10: the pickup head tracks a 2 um disk deformation.
# Identification with a training signal 0-2 s, AIC tracking from 2 s.
/**:
  ros__parameters:
    scenario: tracking
    seed: 1
    duration_s: 3.0
/nfodd/plant_sim:
  ros__parameters:
    disk_deformation_pp_um: 2.0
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
    mode: tracking
    identification_end_s: 2.0
    control_start_s: 2.0
