//! Derived channels, for looking rather than reading: what the paper's
//! figures show, computed from the graph's messages as they arrive and
//! published as JSON (one object per step), so a plot needs no expression:
//!
//! - `/ftc/live/tracking_error`: per follower ||x_i(k) - x_0(k)||,
//! - `/ftc/live/fault_error`: per agent ||f_a_hat - f_a|| and ||f_s_hat - f_s||,
//! - `/ftc/live/trigger`: per agent whether it fired at k (0/1) and its sigma,
//! - `/ftc/live/delays`: per sensor link j -> i the delay (steps) of each
//!   packet delivered at k (`link_j_i`, from `packets_in`), and per
//!   actuator link the delay of the newest control sequence delivered to
//!   follower i at k (`actuator_i`: k minus its generation step, from
//!   `control_in`): one message per delivery that has any.
//!
//! No I/O: the node decodes the messages and hands their fields in.

use std::collections::BTreeMap;

use ftc_params::agent_name;
use serde_json::{json, Map, Value};

pub const TRACKING: &str = "/ftc/live/tracking_error";
pub const FAULTS: &str = "/ftc/live/fault_error";
pub const TRIGGER: &str = "/ftc/live/trigger";
pub const DELAYS: &str = "/ftc/live/delays";

/// Steps kept waiting for their last message (older ones are dropped).
const WINDOW: u64 = 256;

/// A derived channel: its topic and JSON schema.
pub struct DerivedChannel {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema: String,
}

/// One input message's fields.
pub enum Input<'a> {
    State {
        agent: usize,
        step: u64,
        x: &'a [f64],
        f_a: &'a [f64],
        f_s: &'a [f64],
    },
    Estimate {
        agent: usize,
        step: u64,
        f_a_hat: &'a [f64],
        f_s_hat: &'a [f64],
    },
    Trigger {
        agent: usize,
        step: u64,
        fired: bool,
        sigma: f64,
    },
    /// Packets (sender, step stamped) handed to `receiver` at `step`.
    Delivery {
        receiver: usize,
        step: u64,
        packets: Vec<(usize, u64)>,
    },
    /// Control sequences (their generation steps) handed to follower
    /// `receiver` at `step`.
    Control {
        receiver: usize,
        step: u64,
        generated: Vec<u64>,
    },
}

/// An agent's x, f_a, f_s of one step.
type StateOf = (Vec<f64>, Vec<f64>, Vec<f64>);

#[derive(Default)]
struct StepBuf {
    state: BTreeMap<usize, StateOf>,
    estimate: BTreeMap<usize, (Vec<f64>, Vec<f64>)>,
    trigger: BTreeMap<usize, (bool, f64)>,
    /// Which of tracking, faults, trigger have been published.
    sent: [bool; 3],
}

/// The derived channels' state: the steps whose messages are not all in yet.
pub struct Derived {
    agents: usize,
    steps: BTreeMap<u64, StepBuf>,
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Inserts `k: v` unless `v` is what JSON cannot carry (NaN, infinities):
/// such a value is left out, so that every field is a plain JSON number as
/// the schema says (Foxglove and Lichtblick read a JSON schema's `type`
/// only as one string: `["number", "null"]` makes them refuse the channel).
fn put(m: &mut Map<String, Value>, k: String, v: f64) {
    if let Some(n) = serde_json::Number::from_f64(v) {
        m.insert(k, Value::Number(n));
    }
}

fn schema(title: &str, fields: &[(String, Value)]) -> String {
    let mut props = Map::new();
    props.insert("step".into(), json!({"type": "integer"}));
    for (k, v) in fields {
        props.insert(k.clone(), v.clone());
    }
    json!({"title": title, "type": "object", "properties": props}).to_string()
}

impl Derived {
    pub fn new(agents: usize) -> Derived {
        Derived {
            agents,
            steps: BTreeMap::new(),
        }
    }

    /// The derived channels of a graph of `agents` agents.
    pub fn channels(agents: usize) -> Vec<DerivedChannel> {
        let number = json!({"type": "number"});
        let per = |from: usize, v: &Value| -> Value {
            let p: Map<String, Value> =
                (from..agents).map(|i| (agent_name(i), v.clone())).collect();
            json!({"type": "object", "properties": p})
        };
        let followers: Vec<(String, Value)> = (1..agents)
            .map(|i| (agent_name(i), number.clone()))
            .collect();
        let pair = json!({"type": "object", "properties": {"f_a": number, "f_s": number}});
        let agents_pairs: Vec<(String, Value)> =
            (0..agents).map(|i| (agent_name(i), pair.clone())).collect();
        let mut links = Vec::new();
        links.push(("receiver".to_string(), json!({"type": "string"})));
        for i in 1..agents {
            for j in 0..agents {
                links.push((format!("link_{j}_{i}"), json!({"type": "integer"})));
            }
            links.push((format!("actuator_{i}"), json!({"type": "integer"})));
        }
        vec![
            DerivedChannel {
                topic: TRACKING,
                schema_name: "ftc_live/TrackingError",
                schema: schema("||x_i - x_0|| per follower", &followers),
            },
            DerivedChannel {
                topic: FAULTS,
                schema_name: "ftc_live/FaultError",
                schema: schema(
                    "||f_a_hat - f_a||, ||f_s_hat - f_s|| per agent",
                    &agents_pairs,
                ),
            },
            DerivedChannel {
                topic: TRIGGER,
                schema_name: "ftc_live/Trigger",
                schema: schema(
                    "trigger instants (0/1) and sigma per agent",
                    &[
                        ("fired".to_string(), per(0, &json!({"type": "integer"}))),
                        ("sigma".to_string(), per(0, &number)),
                    ],
                ),
            },
            DerivedChannel {
                topic: DELAYS,
                schema_name: "ftc_live/Delays",
                schema: schema(
                    "delay (steps) of each packet delivered, per sensor link j -> i, \
                     and of the newest control sequence, per actuator link i",
                    &links,
                ),
            },
        ]
    }

    /// Takes one message's fields; returns the derived messages it completes.
    pub fn input(&mut self, i: Input<'_>) -> Vec<(&'static str, Value)> {
        let (step, agent) = match &i {
            Input::State { agent, step, .. }
            | Input::Estimate { agent, step, .. }
            | Input::Trigger { agent, step, .. } => (*step, *agent),
            Input::Delivery {
                receiver,
                step,
                packets,
            } => return delays(*receiver, *step, packets).into_iter().collect(),
            Input::Control {
                receiver,
                step,
                generated,
            } => {
                return actuator_delay(*receiver, *step, generated)
                    .into_iter()
                    .collect()
            }
        };
        if agent >= self.agents
            || self
                .steps
                .keys()
                .next_back()
                .is_some_and(|&k| step + WINDOW < k)
        {
            return Vec::new();
        }
        let b = self.steps.entry(step).or_default();
        match i {
            Input::State { x, f_a, f_s, .. } => {
                b.state
                    .insert(agent, (x.to_vec(), f_a.to_vec(), f_s.to_vec()));
            }
            Input::Estimate {
                f_a_hat, f_s_hat, ..
            } => {
                b.estimate
                    .insert(agent, (f_a_hat.to_vec(), f_s_hat.to_vec()));
            }
            Input::Trigger { fired, sigma, .. } => {
                b.trigger.insert(agent, (fired, sigma));
            }
            Input::Delivery { .. } | Input::Control { .. } => {}
        }
        let out = complete(step, self.agents, b);
        if b.sent.iter().all(|s| *s) {
            self.steps.remove(&step);
        }
        while self.steps.keys().next().is_some_and(|&k| k + WINDOW < step) {
            self.steps.pop_first();
        }
        out
    }

    /// Steps waiting for messages (bounded by the window).
    pub fn pending(&self) -> usize {
        self.steps.len()
    }
}

/// What step `step`'s buffer now has in full and was not yet published.
fn complete(step: u64, agents: usize, b: &mut StepBuf) -> Vec<(&'static str, Value)> {
    let mut out = Vec::new();
    if !b.sent[0] && b.state.len() == agents {
        let mut m = Map::new();
        m.insert("step".into(), json!(step));
        let x0 = &b.state[&0].0;
        for i in 1..agents {
            put(&mut m, agent_name(i), dist(&b.state[&i].0, x0));
        }
        out.push((TRACKING, Value::Object(m)));
        b.sent[0] = true;
    }
    if !b.sent[1] && b.state.len() == agents && b.estimate.len() == agents {
        let mut m = Map::new();
        m.insert("step".into(), json!(step));
        for i in 0..agents {
            let (_, f_a, f_s) = &b.state[&i];
            let (fa_hat, fs_hat) = &b.estimate[&i];
            let mut pair = Map::new();
            put(&mut pair, "f_a".into(), dist(fa_hat, f_a));
            put(&mut pair, "f_s".into(), dist(fs_hat, f_s));
            m.insert(agent_name(i), Value::Object(pair));
        }
        out.push((FAULTS, Value::Object(m)));
        b.sent[1] = true;
    }
    if !b.sent[2] && b.trigger.len() == agents {
        let fired: Map<String, Value> = b
            .trigger
            .iter()
            .map(|(i, (f, _))| (agent_name(*i), json!(u8::from(*f))))
            .collect();
        let mut sigma = Map::new();
        for (i, (_, s)) in &b.trigger {
            put(&mut sigma, agent_name(*i), *s);
        }
        out.push((
            TRIGGER,
            json!({"step": step, "fired": fired, "sigma": sigma}),
        ));
        b.sent[2] = true;
    }
    out
}

/// The delays of the packets of one delivery (None if it has none).
fn delays(receiver: usize, step: u64, packets: &[(usize, u64)]) -> Option<(&'static str, Value)> {
    if packets.is_empty() {
        return None;
    }
    let mut m = Map::new();
    m.insert("step".into(), json!(step));
    m.insert("receiver".into(), json!(agent_name(receiver)));
    for (from, stamp) in packets {
        m.insert(
            format!("link_{from}_{receiver}"),
            json!(step.saturating_sub(*stamp)),
        );
    }
    Some((DELAYS, Value::Object(m)))
}

/// The delay of the newest control sequence of one delivery to follower
/// `receiver` (None if it has none).
fn actuator_delay(receiver: usize, step: u64, generated: &[u64]) -> Option<(&'static str, Value)> {
    let newest = generated.iter().max()?;
    Some((
        DELAYS,
        json!({
            "step": step,
            "receiver": agent_name(receiver),
            format!("actuator_{receiver}"): step.saturating_sub(*newest),
        }),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(d: &mut Derived, agent: usize, step: u64, x: &[f64]) -> Vec<(&'static str, Value)> {
        d.input(Input::State {
            agent,
            step,
            x,
            f_a: &[1.0],
            f_s: &[0.0],
        })
    }

    #[test]
    fn tracking_error_once_every_agent_has_its_state_of_the_step() {
        let mut d = Derived::new(3);
        assert!(state(&mut d, 1, 4, &[3.0, 4.0]).is_empty());
        assert!(state(&mut d, 0, 4, &[0.0, 0.0]).is_empty());
        let out = state(&mut d, 2, 4, &[0.0, 1.0]);
        assert_eq!(
            out,
            vec![(
                TRACKING,
                json!({"step": 4, "follower_1": 5.0, "follower_2": 1.0})
            )]
        );
        // Another step's messages do not mix in; an unknown agent is ignored.
        assert!(state(&mut d, 0, 5, &[1.0, 1.0]).is_empty());
        assert!(state(&mut d, 7, 5, &[1.0, 1.0]).is_empty());
    }

    #[test]
    fn fault_errors_triggers_and_the_buffer_is_freed() {
        let mut d = Derived::new(2);
        for a in 0..2 {
            state(&mut d, a, 0, &[0.0]);
            d.input(Input::Trigger {
                agent: a,
                step: 0,
                fired: a == 1,
                sigma: 0.5,
            });
        }
        let out = d.input(Input::Estimate {
            agent: 0,
            step: 0,
            f_a_hat: &[1.0],
            f_s_hat: &[0.0],
        });
        assert!(out.is_empty());
        let out = d.input(Input::Estimate {
            agent: 1,
            step: 0,
            f_a_hat: &[4.0],
            f_s_hat: &[f64::NAN],
        });
        assert_eq!(
            out,
            vec![(
                FAULTS,
                json!({"step": 0, "leader": {"f_a": 0.0, "f_s": 0.0}, "follower_1": {"f_a": 3.0}})
            )]
        );
        assert_eq!(d.pending(), 0, "a step with everything published is freed");
    }

    #[test]
    fn trigger_instants_and_delays() {
        let mut d = Derived::new(2);
        assert!(d
            .input(Input::Trigger {
                agent: 0,
                step: 3,
                fired: true,
                sigma: 0.1
            })
            .is_empty());
        let out = d.input(Input::Trigger {
            agent: 1,
            step: 3,
            fired: false,
            sigma: 0.2,
        });
        assert_eq!(
            out,
            vec![(
                TRIGGER,
                json!({"step": 3, "fired": {"leader": 1, "follower_1": 0}, "sigma": {"leader": 0.1, "follower_1": 0.2}})
            )]
        );
        let out = d.input(Input::Delivery {
            receiver: 1,
            step: 9,
            packets: vec![(0, 7), (1, 9)],
        });
        assert_eq!(
            out,
            vec![(
                DELAYS,
                json!({"step": 9, "receiver": "follower_1", "link_0_1": 2, "link_1_1": 0})
            )]
        );
        assert!(d
            .input(Input::Delivery {
                receiver: 1,
                step: 9,
                packets: vec![]
            })
            .is_empty());
    }

    #[test]
    fn actuator_delays_are_the_newest_sequence_age() {
        let mut d = Derived::new(3);
        let out = d.input(Input::Control {
            receiver: 2,
            step: 12,
            generated: vec![8, 10, 9],
        });
        assert_eq!(
            out,
            vec![(
                DELAYS,
                json!({"step": 12, "receiver": "follower_2", "actuator_2": 2})
            )]
        );
        let none = d.input(Input::Control {
            receiver: 2,
            step: 13,
            generated: vec![],
        });
        assert!(none.is_empty(), "an empty delivery has no delay: {none:?}");
        let s: Value = serde_json::from_str(&Derived::channels(3)[3].schema).unwrap();
        assert!(s["properties"]["actuator_1"].is_object());
        assert!(s["properties"]["actuator_2"].is_object());
        assert!(
            s["properties"]["actuator_0"].is_null(),
            "the leader has no actuator link"
        );
    }

    #[test]
    fn incomplete_steps_are_bounded() {
        let mut d = Derived::new(2);
        for k in 0..1000 {
            state(&mut d, 0, k, &[0.0]);
        }
        assert!(d.pending() <= WINDOW as usize + 1);
        let names: Vec<&str> = Derived::channels(3).iter().map(|c| c.topic).collect();
        assert_eq!(names, [TRACKING, FAULTS, TRIGGER, DELAYS]);
        let s: Value = serde_json::from_str(&Derived::channels(3)[3].schema).unwrap();
        assert!(s["properties"]["link_0_2"].is_object());
        assert!(s["properties"]["link_2_1"].is_object());
    }

    /// Every `type` in the derived channels' schemas is one string: Foxglove's
    /// and Lichtblick's JSON-schema reader (parseJsonSchema) refuses a channel
    /// with `"type": ["number", "null"]` ("Failed to parse channel schema").
    #[test]
    fn schema_types_are_single_strings() {
        fn walk(v: &Value, at: &str) {
            if let Some(o) = v.as_object() {
                if let Some(t) = o.get("type") {
                    assert!(t.is_string(), "{at}: type {t}");
                }
                for (k, v) in o {
                    walk(v, &format!("{at}.{k}"));
                }
            }
        }
        for c in Derived::channels(5) {
            walk(&serde_json::from_str(&c.schema).unwrap(), c.topic);
        }
    }
}
