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
    pub last_step: Option<u64>,
    pub warning: Option<String>,
}

impl Counters {
    pub fn add(&mut self, key: &str, n: u64) {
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

    pub fn get(&self, key: &str) -> u64 {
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

    pub fn entries(&self) -> impl Iterator<Item = (&String, &u64)> {
        self.values.iter()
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
            .values
            .iter()
            .map(|(k, v)| KeyValue {
                key: k.clone(),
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
}
