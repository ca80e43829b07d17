#!/usr/bin/env python3
"""What `ros2 node list` shows of a running graph, by rclpy's graph API.

    node_names.py --expect /netsim,/leader/agent,... [--timeout 30]

Polls get_node_names_and_namespaces() until every expected node is seen
(or the timeout passes), then for one more second (a node there but not
expected shows up too), and prints the sorted full names it saw, without
its own, as a JSON list. Exit 0 if every expected node was seen, 1 if not.
"""

import argparse
import json
import sys
import time

import rclpy


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--expect", required=True, help="comma-separated full node names")
    ap.add_argument("--timeout", type=float, default=30.0)
    a = ap.parse_args()
    expect = set(a.expect.split(","))
    rclpy.init()
    node = rclpy.create_node("ftc_node_names_probe")
    me = node.get_fully_qualified_name()
    seen = set()
    end = time.monotonic() + a.timeout
    settle = None
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
        names = node.get_node_names_and_namespaces()
        seen = {(ns.rstrip("/") + "/" + n) for n, ns in names} - {me}
        if settle is None and expect <= seen:
            settle = time.monotonic() + 1.0
        if settle is not None and time.monotonic() > settle:
            break
    print(json.dumps(sorted(seen)))
    node.destroy_node()
    rclpy.shutdown()
    return 0 if expect <= seen else 1


if __name__ == "__main__":
    sys.exit(main())
