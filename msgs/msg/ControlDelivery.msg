# What the relay hands to one agent at step k: every control sequence due at k.
# Sent at every step, empty or not.
std_msgs/Header header
uint64 step
uint32 receiver
ControlSequence[] sequences
