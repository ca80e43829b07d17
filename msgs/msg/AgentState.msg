# Ground truth of agent i at step k, for evaluation only (not measurable).
std_msgs/Header header
uint64 step
float64[] x
# The faults injected at step k (eq. 3).
float64[] f_a
float64[] f_s
