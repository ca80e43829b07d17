# The fault observer's estimate of step k (eqs. 5-8).
std_msgs/Header header
uint64 step
float64[] x_hat
float64[] f_a_hat
float64[] f_s_hat
# delta(k) = y(k) - C x_hat(k) - F f_s_hat(k)
float64[] residual
