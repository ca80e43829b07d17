//! Health and counters, published on /diagnostics as
//! diagnostic_msgs/DiagnosticArray (one DiagnosticStatus per node).

use std::collections::BTreeMap;

use ftc_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use ftc_msgs::std_msgs::Header;

/// Counters by name: the transport's (`messages_out`, `publish_errors`,
/// `rejected:undecodable`) and those of the recorder, which is not a state
/// machine. A state machine's own counters are a typed struct
/// (`ftc_params::counters!`, the relay's `relay::Counters`), merged into
/// one of these only to be published
/// ([`crate::runner::publish_diagnostics`]).
/// `rejected:<reason>` keys count refused messages.
#[derive(Debug, Clone, Default)]
pub struct Counters {
    values: BTreeMap<String, u64>,
    /// `messages_out`, counted at every publish, out of the map (a lookup
    /// by string per message); None until first counted, as a key of the
    /// map would be absent.
    messages_out: Option<u64>,
    pub last_step: Option<u64>,
    pub warning: Option<String>,
}

/// The key of [`Counters::message_out`].
pub const MESSAGES_OUT: &str = "messages_out";

impl Counters {
    pub fn add(&mut self, key: &str, n: u64) {
        if key == MESSAGES_OUT {
            *self.messages_out.get_or_insert(0) += n;
            return;
        }
        // No String for a key already there (every message counts once).
        match self.values.get_mut(key) {
            Some(v) => *v += n,
            None => {
                self.values.insert(key.to_string(), n);
            }
        }
    }

    pub fn inc(&mut self, key: &str) {
        self.add(key, 1);
    }

    /// One message published: `messages_out` + 1.
    #[inline]
    pub fn message_out(&mut self) {
        *self.messages_out.get_or_insert(0) += 1;
    }

    pub fn get(&self, key: &str) -> u64 {
        if key == MESSAGES_OUT {
            return self.messages_out.unwrap_or(0);
        }
        self.values.get(key).copied().unwrap_or(0)
    }

    /// Counts a refused message and why.
    pub fn reject(&mut self, reason: &str) {
        self.inc("rejected");
        self.inc(&format!("rejected:{reason}"));
    }

    pub fn rejected(&self) -> u64 {
        self.get("rejected")
    }

    /// Every counter by name, in name order.
    pub fn entries(&self) -> impl Iterator<Item = (&str, u64)> {
        let out = self.messages_out.map(|v| (MESSAGES_OUT, v));
        let mut out = out.into_iter().peekable();
        let mut map = self.values.iter().map(|(k, v)| (k.as_str(), *v)).peekable();
        std::iter::from_fn(move || match (out.peek(), map.peek()) {
            (Some(o), Some(m)) if o.0 < m.0 => out.next(),
            (Some(_), None) => out.next(),
            _ => map.next(),
        })
    }

    /// The node's status.
    pub fn status(&self, node_fqn: &str, hardware_id: &str) -> DiagnosticStatus {
        let (level, message) = if let Some(w) = &self.warning {
            (DiagnosticStatus::WARN, w.clone())
        } else if self.rejected() > 0 {
            (
                DiagnosticStatus::WARN,
                format!("{} messages rejected", self.rejected()),
            )
        } else if self.get("deadline_misses") > 0 {
            (
                DiagnosticStatus::WARN,
                format!("{} deadline misses", self.get("deadline_misses")),
            )
        } else {
            (DiagnosticStatus::OK, "ok".to_string())
        };
        let mut values: Vec<KeyValue> = self
            .entries()
            .map(|(k, v)| KeyValue {
                key: k.to_string(),
                value: v.to_string(),
            })
            .collect();
        values.push(KeyValue {
            key: "last_step".into(),
            value: self.last_step.map_or("-".to_string(), |s| s.to_string()),
        });
        DiagnosticStatus {
            level,
            name: node_fqn.to_string(),
            message,
            hardware_id: hardware_id.to_string(),
            values,
        }
    }

    pub fn array(&self, header: Header, node_fqn: &str, hardware_id: &str) -> DiagnosticArray {
        DiagnosticArray {
            header,
            status: vec![self.status(node_fqn, hardware_id)],
        }
    }
}

/// Reads a counter back from a DiagnosticStatus (the launcher's side).
pub fn value_of(status: &DiagnosticStatus, key: &str) -> Option<u64> {
    status
        .values
        .iter()
        .find(|kv| kv.key == key)
        .and_then(|kv| kv.value.parse().ok())
}

#[cfg(test)]
mod tests {
    use super::Counters;

    #[test]
    fn counters_add_to_a_key_or_start_it() {
        let mut c = Counters::default();
        assert_eq!(c.get("messages_out"), 0);
        c.inc("messages_out");
        c.add("messages_out", 4);
        c.add("rejected", 0);
        c.reject("nan");
        assert_eq!(c.get("messages_out"), 5);
        assert_eq!(c.get("rejected"), 1);
        assert_eq!(c.get("rejected:nan"), 1);
    }

    /// `messages_out` is kept out of the map; the status lists every key
    /// in name order all the same, and none that was never counted.
    #[test]
    fn messages_out_takes_its_place_among_the_keys_in_name_order() {
        let mut c = Counters::default();
        let keys = |c: &Counters| -> Vec<String> {
            c.status("/n", "h")
                .values
                .into_iter()
                .map(|kv| kv.key)
                .collect()
        };
        assert_eq!(keys(&c), ["last_step"]);
        c.inc("arrivals");
        c.inc("rejected");
        assert_eq!(keys(&c), ["arrivals", "rejected", "last_step"]);
        c.message_out();
        c.message_out();
        c.inc("zeta");
        assert_eq!(
            keys(&c),
            ["arrivals", "messages_out", "rejected", "zeta", "last_step"]
        );
        assert_eq!(c.get("messages_out"), 2);
        let e: Vec<(&str, u64)> = c.entries().collect();
        assert_eq!(
            e,
            [
                ("arrivals", 1),
                ("messages_out", 2),
                ("rejected", 1),
                ("zeta", 1)
            ]
        );
        let mut only = Counters::default();
        only.message_out();
        let e: Vec<(&str, u64)> = only.entries().collect();
        assert_eq!(e, [("messages_out", 1)]);
        let st = c.status("/n", "h");
        assert_eq!(super::value_of(&st, "messages_out"), Some(2));
    }
}
