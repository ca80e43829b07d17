#!/usr/bin/env python3
"""Drive probe: injects a fault from rclpy during a realtime run and watches
the suite react.

    interop_drive.py --scenario params/paper.yaml --agent 3 --amplitude 0.5 \
        --after-step 300 --result FILE

Publishes one ftc_msgs/FaultCommand (kind actuator, component 0, shape step,
onset -1 = the agent's next step, end -1 = never) on /<agent>/fault_inject
once the run has passed --after-step; then /<agent>/state must show f_a = 0
before and exactly the amplitude from the onset on, and /<agent>/estimate's
f_a_hat must converge to it (within --tol) some steps later and stay there.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import interop_common as ic  # noqa: E402

from rcl_interfaces.msg import Log  # noqa: E402
from ftc_msgs.msg import AgentState, Estimate, FaultCommand  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--agent", type=int, default=3)
    ap.add_argument("--amplitude", type=float, default=0.5)
    ap.add_argument("--after-step", type=int, default=300)
    ap.add_argument("--tol", type=float, default=0.02)
    ap.add_argument("--settle", type=int, default=100,
                    help="steps after the onset by which f_a_hat must be within tol")
    ap.add_argument("--watch", type=int, default=200, help="steps watched after the onset")
    ap.add_argument("--result")
    a = ap.parse_args()

    sc = ic.load_scenario(a.scenario)
    i = a.agent
    ns = ic.agent_ns(i)
    # The agent's own scenario faults on actuator component 0 would add to ours.
    own = [k for k in sc if k.startswith("faults.") and k.endswith(".agent") and sc[k] == i
           and sc.get(k[:-len("agent")] + "kind") == "actuator"]
    node, ex = ic.start_node("interop_drive")
    c = ic.Checks("interop_drive")
    c.check(not own, f"{ic.agent_name(i)} has no actuator fault of its own in the scenario",
            f"{own}")

    state, est, logs = {}, {}, []
    s1 = node.create_subscription(AgentState, f"{ns}/state",
                                  lambda m: state.__setitem__(m.step, m), ic.DEEP)
    s2 = node.create_subscription(Estimate, f"{ns}/estimate",
                                  lambda m: est.__setitem__(m.step, m), ic.DEEP)
    node.create_subscription(Log, "/rosout", logs.append, ic.qos(depth=1000))
    pub = node.create_publisher(FaultCommand, f"{ns}/fault_inject", ic.COMMAND_PUB)
    unmatched = ic.wait_matched(ex, [(s1, 1, "state"), (s2, 1, "estimate")], 30)
    c.check(not unmatched, f"subscribed to {ns}/state and {ns}/estimate", f"{unmatched}")
    # The command topic is volatile: publish only once the agent's reader matched.
    matched = ic.spin_until(ex, lambda: pub.get_subscription_count() >= 1, 30)
    c.check(matched, f"{ns}/fault_inject: the agent's subscription matched this publisher",
            f"{pub.get_subscription_count()} subscriptions")

    def last():
        return max(state) if state else -1
    going = ic.spin_until(ex, lambda: last() >= a.after_step, 60)
    if not c.check(going, f"the run reached step {a.after_step}", f"last step {last()}"):
        return c.finish(a.result)

    cmd = FaultCommand()
    cmd.header.frame_id = ic.agent_name(i)
    cmd.agent = i
    cmd.kind = "actuator"
    cmd.component = 0
    cmd.shape = "step"
    cmd.onset = -1
    cmd.end = -1
    cmd.amplitude = a.amplitude
    seen_at_publish = last()
    t_pub = time.monotonic()
    pub.publish(cmd)
    print(f"published FaultCommand {cmd.kind} {cmd.shape} amplitude {cmd.amplitude} on "
          f"{ns}/fault_inject after step {seen_at_publish}", flush=True)

    def onset():
        ks = [k for k, m in state.items() if k > seen_at_publish - 50 and m.f_a and m.f_a[0] != 0.0]
        return min(ks) if ks else None
    ic.spin_until(ex, lambda: onset() is not None, 10)
    k_on = onset()
    if not c.check(k_on is not None, f"{ns}/state: f_a[0] becomes non-zero after the command",
                   f"at step {k_on}, {time.monotonic() - t_pub:.2f} s after publishing"
                   if k_on is not None else
                   f"nothing within {time.monotonic() - t_pub:.1f} s (last step {last()})"):
        return c.finish(a.result)
    ic.spin_until(ex, lambda: all(k in state and k in est
                                  for k in range(k_on - 50, k_on + a.watch))
                  and any("fault injected" in m.msg for m in logs), 30)
    ks = range(max(0, k_on - 50), k_on + a.watch)
    have = [k for k in ks if k in state and k in est]
    c.check(len(have) == len(ks), f"received state and estimate of steps {ks.start}..{ks.stop - 1}",
            f"{len(have)} of {len(ks)}")
    # onset -1 = the agent's next step when the command arrived: the agent
    # names that step in its log; f_a must start exactly there, after every
    # step this probe had seen when it published.
    mine = [m for m in logs if "fault injected" in m.msg]
    said = [int(m.msg.rsplit("from step ", 1)[1]) for m in mine if "from step " in m.msg]
    c.check(said == [k_on] and k_on > seen_at_publish,
            "onset -1 is the agent's next step: f_a starts at the step the agent's log names, "
            "after the steps seen when publishing",
            f"log says {said}, f_a from step {k_on}, last step seen when published {seen_at_publish}")
    bad_fa = [(k, list(state[k].f_a)) for k in have
              if list(state[k].f_a) != ([0.0] if k < k_on else [a.amplitude])]
    c.check(not bad_fa, f"{ns}/state: f_a = [0.0] before step {k_on}, exactly [{a.amplitude}] "
            f"from it on", f"{bad_fa[:4]}" if bad_fa else f"{len(have)} steps")
    pre = [(k, est[k].f_a_hat[0]) for k in have if k < k_on and abs(est[k].f_a_hat[0]) > a.tol]
    c.check(not pre, f"{ns}/estimate: f_a_hat within {a.tol} of 0 in the 50 steps before the onset",
            f"{pre[:3]}")
    off = [k for k in have if k >= k_on and abs(est[k].f_a_hat[0] - a.amplitude) > a.tol]
    k_conv = (max(off) + 1) if off else k_on
    c.check(k_conv <= k_on + a.settle and k_conv < k_on + a.watch - 20,
            f"{ns}/estimate: f_a_hat converges to {a.amplitude} (within {a.tol}) and stays, "
            f"within {a.settle} steps of the onset",
            f"within tol from step {k_conv} (onset {k_on}, +{k_conv - k_on}); f_a_hat at onset+"
            f"[0, 5, 10, 20, 50]: "
            f"{[round(est[k_on + d].f_a_hat[0], 4) for d in (0, 5, 10, 20, 50) if k_on + d in est]}")
    c.check(len(mine) == 1 and mine[0].level == 20,
            "/rosout: the agent logs the injection once, at INFO",
            f"{[(m.name, m.level, m.msg) for m in mine]}")
    return c.finish(a.result)


if __name__ == "__main__":
    sys.exit(main())
