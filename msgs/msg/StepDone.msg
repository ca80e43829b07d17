# Lockstep mode: a node has finished step k (or, with step = READY, is up
# and subscribed). The coordinator advances /clock when every node is done.
uint64 READY=18446744073709551615
std_msgs/Header header
# Fully qualified node name, e.g. /follower_1/observer.
string node
uint64 step
# Messages this node published at this step on the relay's inputs
# (trigger packets or control sequences), so the relay knows what to wait for.
uint32 sent
