#!/usr/bin/env python3
"""Prints, as JSON, the values of FIELD of every message on TOPIC in a bag,
in log-time order (rosbags, types from msgs/msg).
usage: bag_field.py BAG TOPIC FIELD[,FIELD...] --msg-dir msgs/msg"""

import argparse
import json
from pathlib import Path

from bag_check import register_types


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("topic")
    ap.add_argument("fields")
    ap.add_argument("--msg-dir", action="append", default=[])
    a = ap.parse_args()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    register_types(store, a.msg_dir)
    fields = a.fields.split(",")
    out = []
    with AnyReader([Path(a.bag)], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == a.topic]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            out.append([getattr(m, f) if not hasattr(getattr(m, f), "tolist") else getattr(m, f).tolist() for f in fields])
    print(json.dumps(out))


if __name__ == "__main__":
    main()
