//! Resume state of a respawned node: one serde type per node kind (e.g.
//! `agent_node::Resume`), one encoding. `ftc launch --respawn` gives it as
//! `-p resume.<field>:=<value>` arguments ([`encode`]); the node reads it
//! back from its parameters ([`decode`]). Numbers keep every bit (the
//! shortest representation that reads back to the same f64).

use ftc_params::{ParamMap, ParamValue};
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;

/// `-p resume.<field>:=<value>` for every field of `state`, in its order.
pub fn encode<T: Serialize>(state: &T) -> Vec<String> {
    let Ok(Value::Object(fields)) = serde_json::to_value(state) else {
        panic!("resume state must be a struct of numbers, bools and vectors");
    };
    fields
        .iter()
        .flat_map(|(k, v)| ["-p".to_string(), format!("resume.{k}:={}", text(v))])
        .collect()
}

fn text(v: &Value) -> String {
    match v {
        Value::Array(a) => format!("[{}]", a.iter().map(text).collect::<Vec<_>>().join(", ")),
        Value::Number(n) => match (n.as_u64(), n.as_i64(), n.as_f64()) {
            (Some(u), _, _) => u.to_string(),
            (_, Some(i), _) => i.to_string(),
            (_, _, Some(f)) => format!("{f:?}"),
            _ => n.to_string(),
        },
        other => other.to_string(),
    }
}

fn value(p: &ParamValue) -> Value {
    let num = |d: f64| serde_json::Number::from_f64(d).map_or(Value::Null, Value::Number);
    match p {
        ParamValue::Bool(b) => Value::Bool(*b),
        ParamValue::Integer(i) => Value::from(*i),
        ParamValue::Double(d) => num(*d),
        ParamValue::String(s) => Value::String(s.clone()),
        ParamValue::BoolArray(v) => v.iter().map(|b| Value::Bool(*b)).collect(),
        ParamValue::IntegerArray(v) => v.iter().map(|i| Value::from(*i)).collect(),
        ParamValue::DoubleArray(v) => v.iter().map(|d| num(*d)).collect(),
        ParamValue::StringArray(v) => v.iter().map(|s| Value::String(s.clone())).collect(),
    }
}

/// The resume state in a node's parameters (`resume.*`), or None when the
/// node starts from step 0 (no `resume.step`).
pub fn decode<T: DeserializeOwned>(params: &ParamMap) -> Result<Option<T>, String> {
    if !params.contains_key("resume.step") {
        return Ok(None);
    }
    let fields: serde_json::Map<String, Value> = params
        .iter()
        .filter_map(|(k, v)| Some((k.strip_prefix("resume.")?.to_string(), value(v))))
        .collect();
    serde_json::from_value(Value::Object(fields))
        .map(Some)
        .map_err(|e| format!("resume: parameters resume.*: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    struct S {
        step: u64,
        x: Vec<f64>,
        sigma: f64,
        #[serde(default)]
        in_stall: bool,
    }

    #[test]
    fn round_trip_through_arguments() {
        let s = S {
            step: 41,
            x: vec![0.1, -1e-300, 1.0 / 3.0, 2.0],
            sigma: 0.5,
            in_stall: true,
        };
        let args = encode(&s);
        assert_eq!(
            args,
            [
                "-p",
                "resume.step:=41",
                "-p",
                "resume.x:=[0.1, -1e-300, 0.3333333333333333, 2.0]",
                "-p",
                "resume.sigma:=0.5",
                "-p",
                "resume.in_stall:=true"
            ]
        );
        let mut argv = vec!["--ros-args".to_string()];
        argv.extend(args);
        let ros = crate::RosArgs::parse(argv).unwrap();
        let params: ParamMap = ros.params.into_iter().collect();
        assert_eq!(decode::<S>(&params).unwrap(), Some(s));
        assert_eq!(decode::<S>(&ParamMap::new()).unwrap(), None);
        let mut bad = ParamMap::new();
        bad.insert("resume.step".into(), ParamValue::Integer(3));
        let e = decode::<S>(&bad).unwrap_err();
        assert!(e.contains("missing field `x`"), "{e}");
    }
}
