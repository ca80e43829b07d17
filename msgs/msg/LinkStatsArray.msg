# Every link of the relay, published periodically and at the end of a run.
std_msgs/Header header
uint64 step
LinkStats[] links
