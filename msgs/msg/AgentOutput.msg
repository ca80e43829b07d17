# What agent i emits at step k: its measured output y(k) = C x(k) + F f_s(k)
# and the control u(k) it applied (eq. 3). The observer's input.
std_msgs/Header header
# The step index k; header.stamp = k * sample_time.
uint64 step
float64[] y
float64[] u
# Stamp k* of the control sequence u(k) was taken from, -1 before any.
int64 control_stamp
# Index into that sequence, min(k - k*, tau_bar) (eq. 18), -1 before any.
int32 control_index
# With control.packet_inputs: sequence, that whole sequence, row-major
# (tau_bar + 1) x m (the observer puts it in its packets); empty otherwise
# and before any.
float64[] control_sequence
