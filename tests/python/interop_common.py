"""Shared helpers of the interop_*.py probes (tests/tests/interop.rs).

Each probe is an rclpy program that joins a running `ftc launch` graph in
ROS_DOMAIN_ID, checks what it sees and exits 0 when every check passed, 1
otherwise (one "ok"/"FAIL" line per check on stdout), 2 on bad usage.

Conventions shared by the probes:
  --up FILE      written once the probe's endpoints exist (the Rust test
                 starts `ftc launch` only then);
  --result FILE  a JSON report written at exit;
  SIGTERM/SIGINT ask a probe to stop: it drains what DDS still holds, runs
                 its final checks and exits.
"""

import argparse
import json
import math
import os
import signal
import sys
import time

try:
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from ftc_msgs.msg import StepDone
    import yaml
except ImportError as e:  # never skip: say what is missing
    print(f"FAIL cannot import the ROS 2 Jazzy Python environment: {e}\n"
          f"     (run scripts/ros2-jazzy-env.sh and use its venv; python is {sys.executable},"
          f" PYTHONPATH={os.environ.get('PYTHONPATH', '')})", flush=True)
    sys.exit(1)

READY = StepDone.READY  # 2**64 - 1

# ------------------------------------------------------------------ QoS
# The suite's classes (rosnode/src/topics.rs). Readers here keep a deep
# history so a slow Python reader loses nothing: DDS acknowledges samples
# when they reach the reader's history, not when rclpy takes them.


def probe_parser(fqn=None):
    """A parser with the options the probes share: --scenario (required),
    --fqn (with this default, if given), --up and --result."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    if fqn is not None:
        ap.add_argument("--fqn", default=fqn)
    ap.add_argument("--up")
    ap.add_argument("--result")
    return ap


def qos(reliable=True, transient=True, depth=10000):
    return QoSProfile(
        depth=depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


STEP_PUB = qos(depth=64)            # reliable, transient local, keep last 64
DELIVERIES_PUB = qos(depth=1024)    # reliable, transient local, keep last 1024
CLOCK_PUB = qos(depth=1)            # reliable, transient local, keep last 1
COMMAND_PUB = qos(transient=False, depth=16)
DIAG_PUB = qos(transient=False, depth=64)
DEEP = qos(depth=10000)             # reader of a step / delivery / clock topic
DEEP_VOLATILE = qos(transient=False, depth=10000)  # reader of /diagnostics


# ------------------------------------------------------------------ checks

class Checks:
    """Records named checks; prints one line per check."""

    def __init__(self, name):
        self.name = name
        self.results = []
        self.notes = []

    def check(self, cond, what, detail=""):
        cond = bool(cond)
        self.results.append({"check": what, "ok": cond, "detail": detail})
        line = f"{'ok  ' if cond else 'FAIL'} {what}"
        if detail:
            line += f": {detail}"
        print(line, flush=True)
        return cond

    def note(self, text):
        self.notes.append(text)
        print(f"note {text}", flush=True)

    def failed(self):
        return [r for r in self.results if not r["ok"]]

    def finish(self, result_path, extra=None):
        bad = self.failed()
        report = {"probe": self.name, "checks": self.results, "notes": self.notes,
                  "passed": not bad and bool(self.results)}
        if extra:
            report.update(extra)
        if result_path:
            tmp = result_path + ".tmp"
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(report, f, indent=1, default=str)
            os.replace(tmp, result_path)
        if not self.results:
            print(f"FAIL {self.name}: no check ran", flush=True)
            return 1
        print(f"{self.name}: {len(self.results) - len(bad)} of {len(self.results)} checks passed",
              flush=True)
        return 1 if bad else 0


def short(xs, n=5):
    xs = list(xs)
    return f"{xs[:n]}{' ...' if len(xs) > n else ''} ({len(xs)})"


# ------------------------------------------------------------------ process

class Stop:
    """SIGTERM / SIGINT set a flag (rclpy's own handlers are off)."""

    def __init__(self):
        self.requested = False
        signal.signal(signal.SIGTERM, self._set)
        signal.signal(signal.SIGINT, self._set)

    def _set(self, *_):
        self.requested = True


def init_rclpy():
    """rclpy in ROS_DOMAIN_ID, without rclpy's signal handlers."""
    if "ROS_DOMAIN_ID" not in os.environ:
        print("usage error: ROS_DOMAIN_ID is not set (every DDS test has its own)", flush=True)
        sys.exit(2)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return int(os.environ["ROS_DOMAIN_ID"])


def start_node(fqn, **options):
    """init_rclpy(), then the node `fqn` ("/ns/name", "/name" or "name";
    `options` go to rclpy.create_node) on its own executor: (node, executor)."""
    init_rclpy()
    ns, _, name = fqn.rpartition("/")
    node = rclpy.create_node(name, namespace=ns or "/", **options)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    return node, ex


def touch(path, text="up\n"):
    if path:
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)


def spin_for(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))


def spin_until(executor, cond, timeout, stop=None):
    """Spins until cond() (True), the timeout or a stop request (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        if stop is not None and stop.requested:
            return bool(cond())
        executor.spin_once(timeout_sec=0.05)
    return bool(cond())


class Activity:
    """Counts callbacks, for draining: spin until nothing arrived for a while."""

    def __init__(self):
        self.last = time.monotonic()
        self.count = 0

    def hit(self):
        self.last = time.monotonic()
        self.count += 1


def drain(executor, activity, idle=1.5, limit=60.0):
    end = time.monotonic() + limit
    while time.monotonic() < end and time.monotonic() - activity.last < idle:
        executor.spin_once(timeout_sec=0.05)


# ------------------------------------------------------------------ graph membership

class Member:
    """What a node outside the suite does to take part in a run: READY on
    /ftc/ready (every second until it sees the run going), and /diagnostics
    with a status named after it and its last step (see the report: the
    launcher waits for the latter from every --expect-node / --external
    node, though only READY is documented)."""

    def __init__(self, node, fqn, hardware_id="", diagnostics=True, announce=True):
        self.node = node
        self.fqn = fqn
        self.hardware_id = hardware_id or fqn.strip("/").split("/")[0]
        self.announcing = announce
        self.running = False
        self.last_step = None
        self.counters = {}
        self.ready_sent = 0
        self.diag_sent = 0
        self.ready_pub = node.create_publisher(StepDone, "/ftc/ready", STEP_PUB)
        self.diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", DIAG_PUB) \
            if diagnostics else None
        # A steady timer: a node with use_sim_time would otherwise tick on /clock.
        self.timer = node.create_timer(1.0, self.tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if announce:
            self.ready()

    def start(self):
        """Starts announcing READY (e.g. once the probe's readers have matched)."""
        if not self.announcing:
            self.announcing = True
            self.ready()

    def stop(self):
        """No more READY or diagnostics (e.g. before draining)."""
        self.timer.cancel()

    def ready(self):
        m = StepDone()
        m.node = self.fqn
        m.step = READY
        m.sent = 0
        self.ready_pub.publish(m)
        self.ready_sent += 1

    def step(self, k):
        self.running = True
        if self.last_step is None or k > self.last_step:
            self.last_step = k

    def tick(self):
        if self.announcing and not self.running:
            self.ready()
        self.diagnostics()

    def diagnostics(self):
        if self.diag_pub is None:
            return
        arr = DiagnosticArray()
        st = DiagnosticStatus()
        st.level = DiagnosticStatus.OK
        st.name = self.fqn
        st.message = "ok"
        st.hardware_id = self.hardware_id
        vals = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counters.items())]
        vals.append(KeyValue(key="last_step",
                             value="-" if self.last_step is None else str(self.last_step)))
        st.values = vals
        arr.status = [st]
        self.diag_pub.publish(arr)
        self.diag_sent += 1


def wait_matched(executor, wanted, timeout, stop=None):
    """Spins until every subscription in `wanted` [(sub, min_publishers, label)]
    has matched at least min_publishers writers (DDS matching on this side);
    returns the ones that had not, as [(label, matched, wanted)]."""
    def missing():
        return [(lab, s.get_publisher_count(), n) for s, n, lab in wanted
                if s.get_publisher_count() < n]
    spin_until(executor, lambda: not missing(), timeout, stop)
    return missing()


# ------------------------------------------------------------------ scenario

def load_scenario(path):
    """The flattened ros__parameters of a scenario file's /** section."""
    with open(path, encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    out = {}
    for sect, body in doc.items():
        if sect not in ("/**",):
            continue
        params = body.get("ros__parameters", {})

        def flat(prefix, d):
            for k, v in d.items():
                name = f"{prefix}.{k}" if prefix else str(k)
                if isinstance(v, dict):
                    flat(name, v)
                else:
                    out[name] = v
        flat("", params)
    return out


def agent_name(i):
    return "leader" if i == 0 else f"follower_{i}"


def agent_ns(i):
    return "/" + agent_name(i)


def sample_ns(sc):
    return int(round(float(sc["sample_time"]) * 1e9))


class RunClock:
    """Realtime: the step the run's timers are at now. The relay fixes the
    wall-clock time t0 of step 0 on /ftc/start_time (transient local) and
    step k starts at t0 + k * period (`period_ms`, else the sample time).
    A probe that goes by the newest step it has read lags behind the run
    whenever it gets less CPU than its streams take (beside a graph at nice
    -5, CI saw a probe 150 steps behind); this does not."""

    def __init__(self, node, sc):
        from rosgraph_msgs.msg import Clock as ClockMsg
        self.t0 = None
        self.period_ns = float(sc["period_ms"]) * 1e6 if sc.get("period_ms") else sample_ns(sc)
        self.sub = node.create_subscription(ClockMsg, "/ftc/start_time", self._on, DEEP)

    def _on(self, m):
        self.t0 = m.clock.sec * 1_000_000_000 + m.clock.nanosec

    def step(self):
        """The current step, None before t0 is known."""
        if self.t0 is None:
            return None
        return max(0, int((time.time_ns() - self.t0) // self.period_ns))


def suite_nodes(followers):
    nodes = ["/netsim"]
    for i in range(followers + 1):
        nodes += [f"{agent_ns(i)}/agent", f"{agent_ns(i)}/observer"]
        if i > 0:
            nodes.append(f"{agent_ns(i)}/controller")
    return nodes


def topology(sc):
    """(adjacency N x N, pinning N) as lists, from topology.adjacency or laplacian."""
    n = int(sc["topology.followers"])
    if "topology.adjacency" in sc:
        a = [float(x) for x in sc["topology.adjacency"]]
        adj = [[a[r * n + c] for c in range(n)] for r in range(n)]
    else:
        lap = [float(x) for x in sc["topology.laplacian"]]
        adj = [[(0.0 if r == c else -lap[r * n + c]) for c in range(n)] for r in range(n)]
    pin = [float(x) for x in sc.get("topology.pinning", [0.0] * n)]
    return adj, pin


def sources(sc, i):
    """As Scenario::sources: the agents whose packets follower i's controller uses."""
    adj, pin = topology(sc)
    n = len(adj)
    ff = bool(sc.get("control.feedforward", False))
    s = []
    if pin[i - 1] > 0.0 or ff:
        s.append(0)
    for j in range(1, n + 1):
        if j == i or adj[i - 1][j - 1] > 0.0:
            s.append(j)
    return s


def stamp_ns(t):
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


# ------------------------------------------------------------------ trajectory.csv

def load_trajectory(path):
    """{(step, agent): {column: text}} and the header."""
    import csv
    rows = {}
    with open(path, encoding="utf-8", newline="") as f:
        r = csv.DictReader(f)
        header = r.fieldnames
        for row in r:
            rows[(int(row["step"]), int(row["agent"]))] = row
    return rows, header


def cols(row, prefix):
    """The floats of columns prefix_0, prefix_1, ... (exact: Rust's {:?} round-trips)."""
    out = []
    j = 0
    while f"{prefix}_{j}" in row:
        out.append(float(row[f"{prefix}_{j}"]))
        j += 1
    return out


def same_floats(a, b):
    a, b = list(a), list(b)
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y))
                                    for x, y in zip(a, b))


# ------------------------------------------------------------------ `ftc topics`

def parse_topic_table(text):
    """Rows of the Markdown table `ftc topics` prints, as dicts."""
    rows = []
    for line in text.splitlines():
        line = line.strip()
        if not line.startswith("|") or line.startswith("|---") or line.startswith("| topic"):
            continue
        cells = line.strip("|").split("|")
        if len(cells) < 6:
            continue
        name, ty, q, pubs, subs = (c.strip() for c in cells[:5])
        what = "|".join(cells[5:]).strip()
        rows.append({"name": name.strip("`"), "type": ty.strip("`"), "qos": q,
                     "publishers": pubs, "subscribers": subs, "what": what})
    return rows
