# Inject a fault into an agent at run time (topic /<agent>/fault_inject).
# The fault adds to what the scenario already injects; fields as in the
# scenario's faults.<name>.* parameters.
std_msgs/Header header
# 0 = leader, 1..N = followers; must be the agent the topic belongs to.
uint32 agent
# actuator | sensor
string kind
uint32 component
# step | ramp | sine | square | exponential | noise
string shape
# First step of the fault; -1 = the agent's next step.
int64 onset
# First step without it; -1 = never.
int64 end
float64 amplitude
float64 frequency
float64 phase
float64 offset
uint32 period
float64 duty
float64 tau
