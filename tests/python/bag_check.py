#!/usr/bin/env python3
"""Opens a rosbag2 bag directory with two independent readers and decodes
every message:

- rosbags (Ternaris): the bag directory with metadata.yaml, MCAP storage;
  message types registered from the .msg files given with --msg-dir (ours)
  plus rosbags' built-in standard types;
- mcap + mcap-ros2-support: each .mcap file, decoding with only the
  schemas inside the file.

Prints one JSON object: per-topic counts from metadata.yaml, from rosbags
and from mcap, plus a few decoded fields for spot checks. Exits 1 on any
decoding failure or disagreement.

usage: bag_check.py BAG_DIR --msg-dir msgs/msg [--msg-dir ...] [--sample TOPIC]
"""

import argparse
import json
import os
import sys
from pathlib import Path

import yaml


def register_types(store, msg_dirs):
    from rosbags.typesys import get_types_from_msg

    types = {}
    for d in msg_dirs:
        d = Path(d)
        pkg = d.parent.name if d.name == "msg" else d.name
        if (d.parent / "package.xml").exists():
            import xml.etree.ElementTree as ET

            pkg = ET.parse(d.parent / "package.xml").getroot().findtext("name") or pkg
        for f in sorted(d.glob("*.msg")):
            types.update(get_types_from_msg(f.read_text(), "%s/msg/%s" % (pkg, f.stem)))
    store.register(types)


def read_rosbags(bag, msg_dirs):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    register_types(store, msg_dirs)
    counts = {}
    samples = {}
    with AnyReader([Path(bag)], default_typestore=store) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic not in samples:
                samples[conn.topic] = {"type": conn.msgtype, "log_time": t, "repr": repr(msg)[:300]}
    return counts, samples


def read_mcap(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts = {}
    decoded_fields = {}
    files = sorted(Path(bag).glob("*.mcap"))
    listed = yaml.safe_load(open(os.path.join(bag, "metadata.yaml")))["rosbag2_bagfile_information"]["relative_file_paths"]
    for f in files:
        if f.name not in listed:
            continue
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            header = reader.get_header()
            if header.profile != "ros2":
                raise SystemExit("%s: profile %r, expected ros2" % (f, header.profile))
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                if schema.encoding != "ros2msg" or channel.message_encoding != "cdr":
                    raise SystemExit("%s: encodings %s/%s" % (channel.topic, schema.encoding, channel.message_encoding))
                if "offered_qos_profiles" not in channel.metadata:
                    raise SystemExit("%s: no offered_qos_profiles in channel metadata" % channel.topic)
                if message.data[:4] not in (b"\x00\x01\x00\x00", b"\x00\x00\x00\x00"):
                    raise SystemExit("%s: no CDR encapsulation header" % channel.topic)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic not in decoded_fields and hasattr(decoded, "header"):
                    decoded_fields[channel.topic] = {
                        "frame_id": decoded.header.frame_id,
                        "stamp_ns": decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec,
                    }
    return counts, decoded_fields


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("--msg-dir", action="append", default=[])
    a = ap.parse_args(argv[1:])
    meta = yaml.safe_load(open(os.path.join(a.bag, "metadata.yaml")))["rosbag2_bagfile_information"]
    if meta["version"] != 9 or meta["storage_identifier"] != "mcap":
        raise SystemExit("metadata.yaml: version %s storage %s" % (meta["version"], meta["storage_identifier"]))
    meta_counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    meta_types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in meta["topics_with_message_count"]}
    rb_counts, samples = read_rosbags(a.bag, a.msg_dir)
    mc_counts, fields = read_mcap(a.bag)
    out = {
        "metadata_counts": meta_counts,
        "metadata_total": meta["message_count"],
        "types": meta_types,
        "rosbags_counts": rb_counts,
        "mcap_counts": mc_counts,
        "headers": fields,
        "samples": samples,
    }
    ok = True
    for topic, n in meta_counts.items():
        if rb_counts.get(topic, 0) != n or mc_counts.get(topic, 0) != n:
            print("count mismatch on %s: metadata %d, rosbags %d, mcap %d" % (topic, n, rb_counts.get(topic, 0), mc_counts.get(topic, 0)), file=sys.stderr)
            ok = False
    if sum(meta_counts.values()) != meta["message_count"]:
        print("metadata message_count %d != sum of topics %d" % (meta["message_count"], sum(meta_counts.values())), file=sys.stderr)
        ok = False
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
