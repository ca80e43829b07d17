# What the relay hands to one agent at step k: every control sequence due at k.
# Sent at every step, empty or not.
std_msgs/Header header
uint64 step
uint32 receiver
ControlSequence[] sequences
# The run's token (`-p run_token:=T`, which `ftc launch` gives the relay,
# the agents and the controllers): the relay writes it in every delivery;
# an agent given a token refuses a delivery that carries another one
# (rejected:wrong_sender). 0: none (a graph started without a token).
uint64 run_token
