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
