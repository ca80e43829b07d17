# What the relay hands to one controller at step k: every trigger packet due at k.
# Sent at every step, empty or not, so the receiver knows nothing else is coming.
std_msgs/Header header
uint64 step
# The follower whose controller receives them.
uint32 receiver
TriggerPacket[] packets
# The run's token (`-p run_token:=T`, which `ftc launch` gives the relay,
# the agents and the controllers): the relay writes it in every delivery;
# a controller given a token refuses a delivery that carries another one
# (rejected:wrong_sender). 0: none (a graph started without a token).
uint64 run_token
