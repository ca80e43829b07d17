//! ROS 2 message types of ftc-mas (the ftc_msgs interface package)
