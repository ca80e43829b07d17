//! ROS 2 parameter files (`--params-file`) and `-p name:=value` overrides.
//!
//! The format is the one `rcl_yaml_param_parser` reads: a mapping from node
//! name patterns (`/**`, `/follower_1/observer`, `/*/controller`, `observer`)
//! to `ros__parameters`, whose nested mappings flatten into dotted names
//! (`trigger: {eps: 0.01}` is the parameter `trigger.eps`). Values are scalars
//! or flat arrays of one type; matrices are flat, row-major arrays.

use std::collections::BTreeMap;
use std::fmt;

use crate::error::ParamError;

/// One parameter value, typed as ROS 2 types it.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Bool(bool),
    Integer(i64),
    Double(f64),
    String(String),
    BoolArray(Vec<bool>),
    IntegerArray(Vec<i64>),
    DoubleArray(Vec<f64>),
    StringArray(Vec<String>),
}

impl ParamValue {
    /// The ROS 2 type name (`rcl_interfaces/msg/ParameterType` wording).
    pub fn type_name(&self) -> &'static str {
        match self {
            ParamValue::Bool(_) => "bool",
            ParamValue::Integer(_) => "integer",
            ParamValue::Double(_) => "double",
            ParamValue::String(_) => "string",
            ParamValue::BoolArray(_) => "bool array",
            ParamValue::IntegerArray(_) => "integer array",
            ParamValue::DoubleArray(_) => "double array",
            ParamValue::StringArray(_) => "string array",
        }
    }

    /// Parses the value part of `-p name:=value` the way ROS 2 does: as YAML.
    pub fn parse_cli(name: &str, text: &str) -> Result<ParamValue, ParamError> {
        let yaml: serde_yaml::Value = serde_yaml::from_str(text)
            .map_err(|e| ParamError::new(name, format!("value '{text}' is not valid YAML: {e}")))?;
        match yaml {
            // `-p name:=` gives an empty string in ROS 2.
            serde_yaml::Value::Null => Ok(ParamValue::String(String::new())),
            other => from_yaml(name, &other),
        }
    }
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn list<T: fmt::Display>(f: &mut fmt::Formatter<'_>, v: &[T]) -> fmt::Result {
            write!(f, "[")?;
            for (i, x) in v.iter().enumerate() {
                if i > 0 {
                    write!(f, ", ")?;
                }
                write!(f, "{x}")?;
            }
            write!(f, "]")
        }
        match self {
            ParamValue::Bool(b) => write!(f, "{b}"),
            ParamValue::Integer(i) => write!(f, "{i}"),
            ParamValue::Double(d) => write!(f, "{d:?}"),
            ParamValue::String(s) => write!(f, "'{s}'"),
            ParamValue::BoolArray(v) => list(f, v),
            ParamValue::IntegerArray(v) => list(f, v),
            ParamValue::DoubleArray(v) => {
                let shown: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
                list(f, &shown)
            }
            ParamValue::StringArray(v) => {
                let shown: Vec<String> = v.iter().map(|x| format!("'{x}'")).collect();
                list(f, &shown)
            }
        }
    }
}

/// A flat set of parameters: dotted name -> value.
pub type ParamMap = BTreeMap<String, ParamValue>;

/// One `node pattern: ros__parameters: {...}` section of a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Section {
    pub pattern: String,
    pub params: ParamMap,
}

/// A parsed parameter file: its sections in file order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ParamFile {
    pub sections: Vec<Section>,
}

fn scalar(name: &str, v: &serde_yaml::Value) -> Result<ParamValue, ParamError> {
    use serde_yaml::Value as Y;
    match v {
        Y::Bool(b) => Ok(ParamValue::Bool(*b)),
        Y::Number(n) => {
            if let Some(i) = n.as_i64() {
                Ok(ParamValue::Integer(i))
            } else if let Some(f) = n.as_f64() {
                if n.is_u64() {
                    Err(ParamError::new(
                        name,
                        format!("integer {n} does not fit in a 64-bit signed integer"),
                    ))
                } else {
                    Ok(ParamValue::Double(f))
                }
            } else {
                Err(ParamError::new(name, format!("value {n} is not a number")))
            }
        }
        Y::String(s) => Ok(ParamValue::String(s.clone())),
        Y::Null => Err(ParamError::new(
            name,
            "has no value (null); give a scalar or a flat array".to_string(),
        )),
        Y::Tagged(t) => scalar(name, &t.value),
        Y::Sequence(_) | Y::Mapping(_) => Err(ParamError::new(
            name,
            "arrays must be flat: nested arrays and mappings inside arrays are not ROS 2 parameters (write matrices flat, row-major)".to_string(),
        )),
    }
}

fn from_yaml(name: &str, v: &serde_yaml::Value) -> Result<ParamValue, ParamError> {
    use serde_yaml::Value as Y;
    match v {
        Y::Sequence(items) => {
            let vals: Vec<ParamValue> = items
                .iter()
                .map(|x| scalar(name, x))
                .collect::<Result<_, _>>()?;
            if vals.is_empty() {
                // An empty array has no type in YAML; ROS 2 refuses it too.
                return Err(ParamError::new(
                    name,
                    "empty arrays have no type and are not allowed".to_string(),
                ));
            }
            // Each value as one type, or None at the first that is not.
            fn all_as<T>(
                vals: &[ParamValue],
                f: impl Fn(&ParamValue) -> Option<T>,
            ) -> Option<Vec<T>> {
                vals.iter().map(f).collect()
            }
            use ParamValue as P;
            if let Some(v) = all_as(&vals, |x| match x {
                P::Integer(i) => Some(*i),
                _ => None,
            }) {
                Ok(P::IntegerArray(v))
            } else if let Some(v) = all_as(&vals, |x| match x {
                // Documented leniency: integers among doubles are read as doubles.
                P::Integer(i) => Some(*i as f64),
                P::Double(d) => Some(*d),
                _ => None,
            }) {
                Ok(P::DoubleArray(v))
            } else if let Some(v) = all_as(&vals, |x| match x {
                P::Bool(b) => Some(*b),
                _ => None,
            }) {
                Ok(P::BoolArray(v))
            } else if let Some(v) = all_as(&vals, |x| match x {
                P::String(s) => Some(s.clone()),
                _ => None,
            }) {
                Ok(P::StringArray(v))
            } else {
                let shown: Vec<String> = vals.iter().map(|x| x.to_string()).collect();
                Err(ParamError::new(
                    name,
                    format!(
                        "array [{}] mixes types; a ROS 2 array holds one type",
                        shown.join(", ")
                    ),
                ))
            }
        }
        other => scalar(name, other),
    }
}

fn flatten(prefix: &str, map: &serde_yaml::Mapping, out: &mut ParamMap) -> Result<(), ParamError> {
    for (k, v) in map {
        let key = match k {
            serde_yaml::Value::String(s) => s.clone(),
            serde_yaml::Value::Number(n) => n.to_string(),
            serde_yaml::Value::Bool(b) => b.to_string(),
            other => {
                return Err(ParamError::new(
                    prefix,
                    format!("parameter name {other:?} is not a string"),
                ))
            }
        };
        if key.is_empty() || key.contains(char::is_whitespace) {
            return Err(ParamError::new(
                &format!("{prefix}{key}"),
                "parameter names may not be empty or contain spaces".to_string(),
            ));
        }
        let name = if prefix.is_empty() {
            key
        } else {
            format!("{prefix}.{key}")
        };
        match v {
            serde_yaml::Value::Mapping(m) => flatten(&name, m, out)?,
            other => {
                let val = from_yaml(&name, other)?;
                if out.insert(name.clone(), val).is_some() {
                    return Err(ParamError::new(&name, "is given twice".to_string()));
                }
            }
        }
    }
    Ok(())
}

impl ParamFile {
    /// Parses the text of a parameter file. `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<ParamFile, ParamError> {
        let doc: serde_yaml::Value = serde_yaml::from_str(text)
            .map_err(|e| ParamError::new(origin, format!("is not valid YAML: {e}")))?;
        let top = match doc {
            serde_yaml::Value::Mapping(m) => m,
            serde_yaml::Value::Null => {
                return Err(ParamError::new(
                    origin,
                    "is empty; expected `/**:` then `ros__parameters:`".to_string(),
                ))
            }
            _ => {
                return Err(ParamError::new(
                    origin,
                    "must be a mapping of node names (e.g. `/**:`) to `ros__parameters:`"
                        .to_string(),
                ))
            }
        };
        let mut sections = Vec::new();
        for (k, v) in &top {
            let pattern = match k {
                serde_yaml::Value::String(s) => s.clone(),
                other => {
                    return Err(ParamError::new(
                        origin,
                        format!("node name {other:?} is not a string"),
                    ))
                }
            };
            let body = match v {
                serde_yaml::Value::Mapping(m) => m,
                _ => {
                    return Err(ParamError::new(
                        &pattern,
                        "node section must be a mapping holding `ros__parameters:`".to_string(),
                    ))
                }
            };
            let mut params = ParamMap::new();
            let mut found = false;
            for (bk, bv) in body {
                match bk.as_str() {
                    Some("ros__parameters") => {
                        found = true;
                        match bv {
                            serde_yaml::Value::Mapping(m) => flatten("", m, &mut params)?,
                            serde_yaml::Value::Null => {}
                            _ => {
                                return Err(ParamError::new(
                                    &pattern,
                                    "`ros__parameters` must be a mapping".to_string(),
                                ))
                            }
                        }
                    }
                    other => {
                        return Err(ParamError::new(
                            &pattern,
                            format!(
                                "unexpected key {:?} in node section; expected `ros__parameters` (is the `/**:` line missing?)",
                                other.unwrap_or("?")
                            ),
                        ))
                    }
                }
            }
            if !found {
                return Err(ParamError::new(
                    &pattern,
                    "node section has no `ros__parameters`".to_string(),
                ));
            }
            sections.push(Section { pattern, params });
        }
        Ok(ParamFile { sections })
    }

    /// Reads and parses a file.
    pub fn load(path: &std::path::Path) -> Result<ParamFile, ParamError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ParamError::new(&shown, format!("cannot be read: {e}")))?;
        ParamFile::parse(&text, &shown)
    }

    /// The parameters that apply to the node with fully qualified name
    /// `fqn` (e.g. `/follower_1/observer`): every matching section, later
    /// sections overriding earlier ones, as `rcl` does.
    pub fn resolve(&self, fqn: &str) -> ParamMap {
        let mut out = ParamMap::new();
        for s in &self.sections {
            if node_pattern_matches(&s.pattern, fqn) {
                for (k, v) in &s.params {
                    out.insert(k.clone(), v.clone());
                }
            }
        }
        out
    }

    /// Parameters of the sections that apply to every node (`/**`).
    pub fn global(&self) -> ParamMap {
        let mut out = ParamMap::new();
        for s in &self.sections {
            if s.pattern == "/**" {
                for (k, v) in &s.params {
                    out.insert(k.clone(), v.clone());
                }
            }
        }
        out
    }
}

/// Does a node-name pattern of a parameter file match a node's fully
/// qualified name? `*` matches one name token, `**` any number of them; a
/// pattern without a leading `/` is a bare node name, matched in any
/// namespace.
pub fn node_pattern_matches(pattern: &str, fqn: &str) -> bool {
    let pat: Vec<&str> = if let Some(rest) = pattern.strip_prefix('/') {
        rest.split('/').filter(|s| !s.is_empty()).collect()
    } else {
        let mut v = vec!["**"];
        v.extend(pattern.split('/').filter(|s| !s.is_empty()));
        v
    };
    let name: Vec<&str> = fqn.split('/').filter(|s| !s.is_empty()).collect();
    fn go(p: &[&str], n: &[&str]) -> bool {
        match p.split_first() {
            None => n.is_empty(),
            Some((&"**", rest)) => (0..=n.len()).any(|i| go(rest, &n[i..])),
            Some((tok, rest)) => match n.split_first() {
                Some((head, nrest)) => token_matches(tok, head) && go(rest, nrest),
                None => false,
            },
        }
    }
    go(&pat, &name)
}

fn token_matches(pat: &str, tok: &str) -> bool {
    if pat == "*" {
        return true;
    }
    if !pat.contains('*') {
        return pat == tok;
    }
    // Simple glob inside one token.
    let parts: Vec<&str> = pat.split('*').collect();
    let mut rest = tok;
    for (i, part) in parts.iter().enumerate() {
        if i == 0 {
            match rest.strip_prefix(part) {
                Some(r) => rest = r,
                None => return false,
            }
        } else if i == parts.len() - 1 {
            return rest.ends_with(part);
        } else {
            match rest.find(part) {
                Some(pos) => rest = &rest[pos + part.len()..],
                None => return false,
            }
        }
    }
    rest.is_empty()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flattens_nested_names_and_types() {
        let f = ParamFile::parse(
            "/**:\n  ros__parameters:\n    steps: 300\n    trigger:\n      eps: 0.01\n      law: paper\n    system:\n      A: [0.2, 0.3, 0.6, 0.5]\n      F: [0, 1]\n",
            "t",
        )
        .unwrap();
        let g = f.global();
        assert_eq!(g["steps"], ParamValue::Integer(300));
        assert_eq!(g["trigger.eps"], ParamValue::Double(0.01));
        assert_eq!(g["trigger.law"], ParamValue::String("paper".into()));
        assert_eq!(
            g["system.A"],
            ParamValue::DoubleArray(vec![0.2, 0.3, 0.6, 0.5])
        );
        assert_eq!(g["system.F"], ParamValue::IntegerArray(vec![0, 1]));
    }

    #[test]
    fn sections_override_in_order() {
        let f = ParamFile::parse(
            "/**:\n  ros__parameters:\n    a: 1\n/follower_1/observer:\n  ros__parameters:\n    a: 2\n",
            "t",
        )
        .unwrap();
        assert_eq!(
            f.resolve("/follower_1/observer")["a"],
            ParamValue::Integer(2)
        );
        assert_eq!(
            f.resolve("/follower_2/observer")["a"],
            ParamValue::Integer(1)
        );
    }

    #[test]
    fn patterns() {
        assert!(node_pattern_matches("/**", "/a/b"));
        assert!(node_pattern_matches("/*/observer", "/follower_1/observer"));
        assert!(!node_pattern_matches("/*/observer", "/a/b/observer"));
        assert!(node_pattern_matches("/**/observer", "/a/b/observer"));
        assert!(node_pattern_matches("observer", "/follower_3/observer"));
        assert!(node_pattern_matches(
            "/follower_*/controller",
            "/follower_12/controller"
        ));
        assert!(!node_pattern_matches(
            "/follower_*/controller",
            "/leader/controller"
        ));
    }

    #[test]
    fn refuses_mixed_and_nested_arrays() {
        let e = ParamFile::parse("/**:\n  ros__parameters:\n    a: [1, x]\n", "t").unwrap_err();
        assert_eq!(e.param, "a");
        let e = ParamFile::parse("/**:\n  ros__parameters:\n    a: [[1, 2]]\n", "t").unwrap_err();
        assert!(e.message.contains("flat"), "{e}");
        let e = ParamFile::parse("a: 1\n", "t").unwrap_err();
        assert!(e.to_string().contains("ros__parameters"), "{e}");
    }

    #[test]
    fn cli_values_are_yaml() {
        assert_eq!(
            ParamValue::parse_cli("x", "3").unwrap(),
            ParamValue::Integer(3)
        );
        assert_eq!(
            ParamValue::parse_cli("x", "3.5").unwrap(),
            ParamValue::Double(3.5)
        );
        assert_eq!(
            ParamValue::parse_cli("x", "true").unwrap(),
            ParamValue::Bool(true)
        );
        assert_eq!(
            ParamValue::parse_cli("x", "[1.0, 2]").unwrap(),
            ParamValue::DoubleArray(vec![1.0, 2.0])
        );
        assert_eq!(
            ParamValue::parse_cli("x", "auto").unwrap(),
            ParamValue::String("auto".into())
        );
    }
}
