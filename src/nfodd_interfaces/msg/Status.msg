# Live status of the flying-height loop for a person watching (inverse_controller, ~10 Hz wall
# clock): ros2 topic echo /nfodd/status. Not for analysis (the per-sample topics are).
uint64 sample_index          # samples the controller has processed
float64 time_s               # simulated time of sample_index (s)
float64 flying_height_mean_nm  # LDV flying height (slider - disk), mean over the last revolution
float64 flying_height_pp_nm    # ... and its max - min over the last revolution (NaN: no valid sample)
float64 setpoint_nm          # accepted flying-height setpoint (nm)
string phase                 # identifying, free, controlling, open_loop or fault (AIC off by its guard)
bool control_enabled         # the control_enabled parameter
string guard_state           # divergence guard of the control loop: ok, frozen or off
float64 model_error_rms_nm   # rms over the last revolution of d - P_hat u (the controller's model copy, means removed)
