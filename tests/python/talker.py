#!/usr/bin/env python3
"""An rclpy publisher of std_msgs/String on /chatter: waits until something
subscribes (the recorder), publishes N messages 'hello <i>', waits until
they are acknowledged, exits. usage: talker.py N"""

import sys
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
from std_msgs.msg import String


def main():
    n = int(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("talker")
    qos = QoSProfile(depth=n, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(String, "/chatter", qos)
    deadline = time.monotonic() + 60
    while pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            print("no subscriber on /chatter", file=sys.stderr)
            sys.exit(1)
        rclpy.spin_once(node, timeout_sec=0.05)
    for i in range(n):
        pub.publish(String(data="hello %d" % i))
    # Reliable: give the middleware time to deliver before tearing down.
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
    node.destroy_node()
    rclpy.shutdown()
    print("published %d" % n)


if __name__ == "__main__":
    main()
