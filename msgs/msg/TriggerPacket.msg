# The packet an event trigger sends: D(k) = (agent, k, x_hat(k), f_a_hat(k), u(k)),
# the paper's D_ks plus the applied control the receivers' predictor needs.
std_msgs/Header header
# 0 = leader, 1..N = followers.
uint32 agent
# The step k whose estimate this is.
uint64 stamp_step
float64[] x_hat
float64[] f_a_hat
float64[] u
# With control.packet_inputs: sequence, the control sequence the agent held at
# stamp_step, row-major (tau_bar + 1) x m, and its stamp k* (<= stamp_step):
# receivers predict the sender with u(t) = U[min(t - k*, tau_bar)]. Empty and
# -1 otherwise (receivers hold u).
int64 control_stamp
float64[] control_sequence
