# A flying-height setpoint the inverse controller accepted (published once per accepted change
# and once at the start, on a latched topic: a late subscriber gets the recent history).
uint64 sample_index      # the first sample whose command x(k) uses this setpoint
float64 setpoint_nm      # flying-height setpoint (nm)
string source            # initial, topic, service, parameter or schedule
