# Counters of one directed link of the relay.
# sensor (observer -> controller) or actuator (controller -> agent)
string channel
uint32 from_agent
uint32 to_agent
uint64 sent
uint64 dropped
uint64 duplicated
uint64 reordered
# Copies handed to the receiver.
uint64 delivered
# Copies that reached the relay after their delivery step (realtime mode).
uint64 late
# delay_histogram[tau] = copies delivered after tau steps (index 0 unused).
uint64[] delay_histogram
