# The inverse controller's control_enabled state (published once per change and once at the
# start, on a latched topic). AIC drives the PZT while it is true and control_start_s is reached.
uint64 sample_index      # the first sample processed with this state (its drive is for sample_index + L)
bool enabled             # control_enabled
string source            # initial, service, parameter or schedule
