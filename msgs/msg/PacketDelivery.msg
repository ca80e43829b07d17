# What the relay hands to one controller at step k: every trigger packet due at k.
# Sent at every step, empty or not, so the receiver knows nothing else is coming.
std_msgs/Header header
uint64 step
# The follower whose controller receives them.
uint32 receiver
TriggerPacket[] packets
