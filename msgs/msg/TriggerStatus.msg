# The event trigger's decision at step k (eqs. 10-12).
std_msgs/Header header
uint64 step
bool fired
# ||e(k)||, before the reset a firing causes.
float64 err_norm
# sigma(k) ||x_hat(k)|| + eps
float64 threshold
# sigma(k), the value the test used.
float64 sigma
# Steps since the last transmission (0 when fired).
uint64 silent_steps
# True on the step a stall is detected: silent for trigger.stall_steps with ||e|| > eps.
bool stall
