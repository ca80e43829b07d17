#!/usr/bin/env python3
"""Checks the Rust side's CDR against rclpy's (ROS 2 Jazzy, rmw_fastrtps_cpp).

    eval "$(scripts/ros2-jazzy-env.sh)"
    python3 tests/python/cdr_roundtrip.py CASES.json
    python3 tests/python/cdr_roundtrip.py --write-sample OUT.json   # rclpy-made cases

CASES.json maps a type name to one serialized message and the same message
as JSON:

    {"ftc_msgs/msg/AgentOutput": {"cdr_hex": "00010000...", "json": {...}}, ...}

cdr_hex includes the 4-byte encapsulation header (00 01 00 00: plain CDR,
little-endian); json uses the .msg field names, nested messages as objects,
arrays as lists. A value may also be a list of such objects (several cases
for one type). For each case:

  1. rclpy.serialization.deserialize_message(bytes, type);
  2. the result, turned into plain values (our own converter over
     get_fields_and_field_types(); rosidl_runtime_py is not on PyPI), must
     equal json: same keys, integers equal, strings equal, floats bit for bit
     (float64 as parsed, float32 after rounding the JSON number to float32;
     NaN equals NaN);
  3. serialize_message() of it must give back the input bytes exactly.
     rclpy (rmw_fastrtps_cpp's rmw_serialize) leaves CDR padding bytes
     uninitialized and returns a buffer as long as its size *estimate*,
     which can exceed the data (seen: 8 bytes of garbage after an
     AgentOutput). So the bytes are compared at every non-padding offset,
     over the input's length; in addition the input must be the canonical
     encoding: padding bytes zero, nothing after the last field. Padding
     offsets and the length come from this script's own XCDR1 encoder over
     get_fields_and_field_types(), which is checked against rclpy's bytes on
     every case (a disagreement is reported as an internal error, exit 2).

Prints one line per case; exit status 0 when all pass, 1 at the first
difference (with the type, the field path and both values, or the first
differing byte), 2 on bad usage or unreadable input.
"""

import argparse
import array
import importlib
import json
import math
import re
import struct
import sys

INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1), "uint8": (0, 2**8 - 1), "octet": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1), "uint64": (0, 2**64 - 1),
    "char": (0, 2**8 - 1),
}
FLOATS = ("double", "float", "long double")


class Mismatch(Exception):
    pass


class InternalError(Exception):
    pass


class BadInput(Exception):
    pass


# ------------------------------------------------------------ types

def resolve_type(name):
    """'pkg/msg/Type' or 'pkg/Type' -> the rclpy message class."""
    parts = name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        pkg, ty = parts[0], parts[2]
    elif len(parts) == 2:
        pkg, ty = parts
    else:
        raise BadInput(f"type name {name!r} is not pkg/msg/Type")
    try:
        mod = importlib.import_module(f"{pkg}.msg")
    except ImportError as e:
        raise BadInput(f"cannot import {pkg}.msg for {name}: {e}")
    cls = getattr(mod, ty, None)
    if cls is None or not hasattr(cls, "get_fields_and_field_types"):
        raise BadInput(f"{pkg}.msg has no message type {ty}")
    return cls


def split_type(ty):
    """A get_fields_and_field_types() type -> (element type, kind, bound).

    kind: 'scalar', 'sequence' (bound None or int) or 'array' (bound = size).
    """
    m = re.fullmatch(r"sequence<(.+?)(?:, (\d+))?>", ty)
    if m:
        return m.group(1), "sequence", int(m.group(2)) if m.group(2) else None
    m = re.fullmatch(r"(.+)\[(\d+)\]", ty)
    if m:
        return m.group(1), "array", int(m.group(2))
    return ty, "scalar", None


def is_string(ty):
    return re.fullmatch(r"w?string(<\d+>)?", ty) is not None


def is_nested(ty):
    return "/" in ty


# ------------------------------------------------------------ msg -> plain

def scalar_plain(v, ty):
    if hasattr(v, "item") and not isinstance(v, (bytes, str)):  # numpy scalar
        v = v.item()
    if ty == "octet" and isinstance(v, (bytes, bytearray)):
        return v[0]
    if ty in FLOATS:
        return float(v)
    if ty == "boolean":
        return bool(v)
    return v


def to_plain(msg):
    """A message as plain dicts, lists, ints, floats, bools and strings."""
    out = {}
    for name, ty in msg.get_fields_and_field_types().items():
        out[name] = value_plain(getattr(msg, name), ty)
    return out


def value_plain(v, ty):
    elem, kind, _ = split_type(ty)
    if kind == "scalar":
        return to_plain(v) if is_nested(ty) else scalar_plain(v, ty)
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, array.array) or hasattr(v, "tolist"):
        v = v.tolist()
    return [value_plain(x, elem) for x in v]


# ------------------------------------------------------------ compare

def f64_bits(x):
    return struct.pack("<d", x)


def f32_bits(x):
    return struct.pack("<f", x)


def describe(v):
    if isinstance(v, float):
        return f"{v!r} ({f64_bits(v)[::-1].hex()})"
    return repr(v)


def compare(path, want, got, ty):
    """Raises Mismatch at the first difference of want (JSON) and got (plain)."""
    elem, kind, bound = split_type(ty)
    if kind != "scalar":
        if not isinstance(want, list):
            raise Mismatch(f"{path}: JSON has {describe(want)}, {ty} needs a list")
        if len(want) != len(got):
            raise Mismatch(f"{path}: JSON has {len(want)} elements, CDR {len(got)} ({ty})")
        for i, (w, g) in enumerate(zip(want, got)):
            compare(f"{path}[{i}]", w, g, elem)
        return
    if is_nested(ty):
        if not isinstance(want, dict):
            raise Mismatch(f"{path}: JSON has {describe(want)}, {ty} needs an object")
        wk, gk = list(want), list(got)
        missing = [k for k in gk if k not in want]
        extra = [k for k in wk if k not in got]
        if missing or extra:
            raise Mismatch(f"{path or '<root>'} ({ty}): JSON lacks {missing}, has unknown {extra}")
        cls = resolve_type(ty)
        for name, fty in cls.get_fields_and_field_types().items():
            compare(f"{path}.{name}" if path else name, want[name], got[name], fty)
        return
    if ty in FLOATS:
        if want is None:
            raise Mismatch(f"{path}: JSON has null for {ty} (NaN or infinity written as "
                           f"null?), CDR has {describe(got)}")
        if isinstance(want, bool) or not isinstance(want, (int, float)):
            raise Mismatch(f"{path}: JSON has {describe(want)}, {ty} needs a number")
        w = float(want)
        if math.isnan(w) and math.isnan(got):
            return
        if ty == "float":
            same = f32_bits(w) == f32_bits(got)
        else:
            same = f64_bits(w) == f64_bits(got)
        if not same:
            raise Mismatch(f"{path}: JSON {describe(w)}, CDR {describe(got)} ({ty})")
        return
    if ty in INT_RANGES:
        if isinstance(want, bool) or not isinstance(want, int):
            raise Mismatch(f"{path}: JSON has {describe(want)}, {ty} needs an integer")
        if want != got:
            raise Mismatch(f"{path}: JSON {want}, CDR {got} ({ty})")
        return
    if ty == "boolean":
        if not isinstance(want, bool) or want != got:
            raise Mismatch(f"{path}: JSON {describe(want)}, CDR {got!r} (boolean)")
        return
    if is_string(ty):
        if not isinstance(want, str) or want != got:
            raise Mismatch(f"{path}: JSON {describe(want)}, CDR {got!r} ({ty})")
        return
    raise BadInput(f"{path}: field type {ty} is not supported by this script")


# ------------------------------------------------------------ canonical CDR

PRIM_FORMATS = {
    "boolean": "<?", "octet": "<B", "char": "<B", "uint8": "<B", "int8": "<b",
    "int16": "<h", "uint16": "<H", "int32": "<i", "uint32": "<I",
    "int64": "<q", "uint64": "<Q", "float": "<f", "double": "<d",
}


class CanonicalCdr:
    """Plain CDR (XCDR1), little-endian, zero padding, of a message's body
    (without the 4-byte encapsulation header; alignment is relative to the
    body's start). Records which bytes are padding and which field each byte
    belongs to."""

    def __init__(self):
        self.buf = bytearray()
        self.pad = []
        self.owner = []

    def _align(self, n, path):
        while len(self.buf) % n:
            self.buf.append(0)
            self.pad.append(True)
            self.owner.append(path)

    def _put(self, b, path):
        self.buf += b
        self.pad += [False] * len(b)
        self.owner += [path] * len(b)

    def message(self, msg, path=""):
        for name, ty in msg.get_fields_and_field_types().items():
            self.value(getattr(msg, name), ty, f"{path}.{name}" if path else name)

    def value(self, v, ty, path):
        elem, kind, _ = split_type(ty)
        if kind != "scalar":
            if isinstance(v, (bytes, bytearray)):
                v = list(v)
            if kind == "sequence":
                self._align(4, path)
                self._put(struct.pack("<I", len(v)), path)
            for i, x in enumerate(v):
                self.value(x, elem, f"{path}[{i}]")
        elif is_nested(ty):
            self.message(v, path)
        elif re.fullmatch(r"string(<\d+>)?", ty):
            b = v.encode("utf-8")
            self._align(4, path)
            self._put(struct.pack("<I", len(b) + 1) + b + b"\0", path)
        elif ty in PRIM_FORMATS:
            fmt = PRIM_FORMATS[ty]
            size = struct.calcsize(fmt)
            if hasattr(v, "item") and not isinstance(v, (bytes, str)):
                v = v.item()
            if isinstance(v, (bytes, bytearray)):
                v = v[0]
            self._align(size, path)
            self._put(struct.pack(fmt, v), path)
        else:
            raise BadInput(f"{path}: field type {ty} is not supported by this script")


def canonical(msg):
    enc = CanonicalCdr()
    enc.message(msg)
    return enc


def first_byte_diff(a, b):
    n = min(len(a), len(b))
    for i in range(n):
        if a[i] != b[i]:
            return i
    return n


def hex_around(data, i):
    lo = max(0, i - 8)
    return f"[{lo}..] {data[lo:i].hex(' ')} >{data[i:i + 1].hex()}< {data[i + 1:i + 9].hex(' ')}"


def check_case(name, case, label):
    from rclpy.serialization import deserialize_message, serialize_message

    if not isinstance(case, dict) or "cdr_hex" not in case or "json" not in case:
        raise BadInput(f"{label}: needs an object with cdr_hex and json")
    cls = resolve_type(name)
    try:
        data = bytes.fromhex(re.sub(r"\s+", "", case["cdr_hex"]))
    except (ValueError, TypeError) as e:
        raise BadInput(f"{label}: cdr_hex is not hex: {e}")
    if len(data) < 4:
        raise Mismatch(f"{label}: {len(data)} bytes, less than the encapsulation header")
    if data[:4] != b"\x00\x01\x00\x00":
        raise Mismatch(f"{label}: encapsulation header {data[:4].hex(' ')}, "
                       f"expected 00 01 00 00 (CDR, little-endian)")
    try:
        msg = deserialize_message(data, cls)
    except Exception as e:
        raise Mismatch(f"{label}: rclpy cannot deserialize the {len(data)} bytes: {e}")
    try:
        compare("", case["json"], to_plain(msg), name_to_field_type(name))
    except Mismatch as e:
        raise Mismatch(f"{label}: field {e}")
    enc = canonical(msg)
    back = serialize_message(msg)
    body = back[4:]
    # The encoder against rclpy: every non-padding byte, and rclpy's buffer
    # at least as long as the data.
    if back[:4] != b"\x00\x01\x00\x00" or len(body) < len(enc.buf) or any(
            body[i] != enc.buf[i] for i in range(len(enc.buf)) if not enc.pad[i]):
        i = next((i for i in range(min(len(body), len(enc.buf)))
                  if not enc.pad[i] and body[i] != enc.buf[i]), min(len(body), len(enc.buf)))
        raise InternalError(
            f"{label}: this script's CDR encoder disagrees with rclpy at body offset {i} "
            f"(field {enc.owner[i] if i < len(enc.owner) else '<end>'})\n"
            f"    rclpy:   {hex_around(body, i)}\n"
            f"    encoder: {hex_around(bytes(enc.buf), i)}")
    # The input against rclpy's bytes (non-padding) and the canonical form.
    got = data[4:]
    n = min(len(got), len(enc.buf))
    for i in range(n):
        if got[i] != body[i] and not enc.pad[i]:
            raise Mismatch(
                f"{label}: byte {i + 4} (offset {i} after the header, field {enc.owner[i]}) "
                f"is {got[i]:02x}, rclpy serializes {body[i]:02x}\n"
                f"    input: {hex_around(got, i)}\n"
                f"    rclpy: {hex_around(body, i)}")
        if got[i] != enc.buf[i]:
            raise Mismatch(
                f"{label}: byte {i + 4} (offset {i} after the header) is padding before "
                f"{enc.owner[i]} and must be 00, the input has {got[i]:02x}")
    if len(got) != len(enc.buf):
        raise Mismatch(
            f"{label}: the input has {len(got)} bytes after the header, the message takes "
            f"{len(enc.buf)} in CDR" + (f" (extra: {got[n:n + 16].hex(' ')})" if len(got) > n else ""))
    return len(data), sum(enc.pad)


def name_to_field_type(name):
    parts = name.split("/")
    return f"{parts[0]}/{parts[-1]}"


def run(path):
    try:
        with open(path, encoding="utf-8") as f:
            cases = json.load(f)
    except (OSError, ValueError) as e:
        raise BadInput(f"cannot read {path}: {e}")
    if not isinstance(cases, dict) or not cases:
        raise BadInput(f"{path}: expected a non-empty object of type name -> case")
    import rclpy  # noqa: F401  (fail early with a clear message)
    n = 0
    for name, case in cases.items():
        group = case if isinstance(case, list) else [case]
        for i, c in enumerate(group):
            label = name if len(group) == 1 else f"{name}[{i}]"
            size, npad = check_case(name, c, label)
            print(f"ok   {label}: {size} bytes; values and bytes match rclpy "
                  f"({npad} padding byte(s), all zero)")
            n += 1
    print(f"cdr round trip: {n} passed, 0 failed")


# ------------------------------------------------------------ sample cases

class Gen:
    """Deterministic, edge-heavy values for --write-sample."""

    DOUBLES = [1.0 / 3.0, -0.0, 5e-324, 1.7976931348623157e308, -2.5, 1e-310,
               0.1, -1e100, 2.0**53 + 1.0, 6.02214076e23]
    STRINGS = ["", "follower_1", "sensor", "ünïcødé ✓", "x" * 37, "/follower_2/observer"]

    def __init__(self, seed):
        self.i = seed

    def next(self):
        self.i += 1
        return self.i

    def scalar(self, ty):
        k = self.next()
        if ty in FLOATS:
            v = self.DOUBLES[k % len(self.DOUBLES)]
            if ty == "float":  # a float32 value, exactly
                v = struct.unpack("<f", struct.pack("<f", v))[0] if abs(v) < 3.4e38 else 0.25
            return v
        if ty in INT_RANGES:
            lo, hi = INT_RANGES[ty]
            v = [lo, hi, 0, 1, hi // 3, lo // 7 if lo else 7][k % 6]
            # rclpy's byte fields take bytes; an int is accepted silently and
            # serialized as garbage.
            return bytes([v]) if ty == "octet" else v
        if ty == "boolean":
            return k % 2 == 0
        if is_string(ty):
            return self.STRINGS[k % len(self.STRINGS)]
        raise BadInput(f"no sample value for {ty}")

    def value(self, ty):
        elem, kind, bound = split_type(ty)
        if kind == "array":
            return [self.value(elem) for _ in range(bound)]
        if kind == "sequence":
            n = self.next() % (3 if is_nested(elem) else 5)
            if bound is not None:
                n = min(n, bound)
            return [self.value(elem) for _ in range(n)]
        if is_nested(ty):
            return self.message(resolve_type(ty))
        return self.scalar(ty)

    def message(self, cls):
        msg = cls()
        for name, ty in cls.get_fields_and_field_types().items():
            setattr(msg, name, self.value(ty))
        return msg


def sample_types():
    names = []
    mod = importlib.import_module("ftc_msgs.msg")
    for attr in sorted(dir(mod)):
        if hasattr(getattr(mod, attr), "get_fields_and_field_types"):
            names.append(f"ftc_msgs/msg/{attr}")
    names += ["std_msgs/msg/Header", "builtin_interfaces/msg/Time",
              "rosgraph_msgs/msg/Clock", "diagnostic_msgs/msg/DiagnosticArray"]
    return names


def write_sample(path):
    from rclpy.serialization import serialize_message
    out = {}
    for k, name in enumerate(sample_types()):
        cls = resolve_type(name)
        cases = []
        for variant in range(2):  # an edge-heavy one and a default one
            msg = Gen(17 * k + 3).message(cls) if variant == 0 else cls()
            # rclpy's bytes, cut to the data's length and with the padding
            # zeroed (rclpy leaves both uninitialized; see the top).
            enc = canonical(msg)
            raw = serialize_message(msg)
            body = bytes(0 if enc.pad[i] else raw[4 + i] for i in range(len(enc.buf)))
            cases.append({"cdr_hex": (raw[:4] + body).hex(), "json": to_plain(msg)})
        out[name] = cases
    with open(path, "w", encoding="utf-8") as f:
        json.dump(out, f, indent=1, ensure_ascii=False)
        f.write("\n")
    print(f"wrote {len(out)} types, {sum(len(v) for v in out.values())} cases to {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="?", help="the JSON file of cases")
    ap.add_argument("--write-sample", metavar="OUT",
                    help="write rclpy-serialized cases of every ftc_msgs type to OUT and exit")
    args = ap.parse_args()
    try:
        if args.write_sample:
            write_sample(args.write_sample)
            return 0
        if not args.cases:
            ap.print_usage(sys.stderr)
            return 2
        run(args.cases)
    except ImportError as e:
        print(f"FAIL cannot import rclpy: {e} (did you eval \"$(scripts/ros2-jazzy-env.sh)\"?)",
              file=sys.stderr)
        return 2
    except BadInput as e:
        print(f"FAIL {e}", file=sys.stderr)
        return 2
    except Mismatch as e:
        print(f"FAIL {e}", file=sys.stderr)
        return 1
    except InternalError as e:
        print(f"INTERNAL ERROR {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
