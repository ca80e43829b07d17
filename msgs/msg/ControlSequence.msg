# The controller's sequence U = [u(k|k), u(k+1|k), ..., u(k+horizon|k)] (eqs. 13-14, 41,
# with the prediction of eqs. 35-36), computed at step k = generation_step.
std_msgs/Header header
# The follower it is for (1..N).
uint32 agent
uint64 generation_step
# tau_bar: the sequence holds horizon + 1 controls.
uint32 horizon
# Size of one control.
uint32 m
# Row-major (horizon + 1) x m.
float64[] u
