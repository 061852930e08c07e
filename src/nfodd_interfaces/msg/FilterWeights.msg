# Snapshot of an adaptive FIR filter's weights.
std_msgs/Header header   # stamp: simulated time of sample_index
uint64 sample_index      # the sample after which the snapshot was taken
float64[] weights        # FIR taps w_0 .. w_{N-1} (filter-internal units: um per um)
