//! ROS 2 command-line arguments, parsed by the suite itself (ros2-client
//! parses none): `--ros-args` followed by `-r/--remap from:=to` (with the
//! special `__ns`, `__node`, and `node:from:=to` for one node),
//! `-p/--param name:=value`, `--params-file FILE`, `--log-level LEVEL` or
//! `--log-level logger:=LEVEL`, `-e/--enclave` (accepted, unused), and `--`
//! to end them. Arguments before `--ros-args` are the program's own.

use std::fmt;
use std::path::PathBuf;

use ftc_params::ParamValue;

#[derive(Debug, Clone, PartialEq)]
pub struct Remap {
    /// Only for this node (the `node:from:=to` form).
    pub node: Option<String>,
    pub from: String,
    pub to: String,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct RosArgs {
    /// The program's own arguments (before `--ros-args`, or after `--`).
    pub program: Vec<String>,
    pub params_files: Vec<PathBuf>,
    pub params: Vec<(String, ParamValue)>,
    pub remaps: Vec<Remap>,
    /// From `-r __ns:=/x`.
    pub namespace: Option<String>,
    /// From `-r __node:=y`.
    pub node_name: Option<String>,
    /// The default log level, if given.
    pub log_level: Option<log::LevelFilter>,
    /// Per-logger levels (`--log-level name:=LEVEL`).
    pub logger_levels: Vec<(String, log::LevelFilter)>,
}

/// A bad argument: the message says which and what was expected.
#[derive(Debug, Clone, PartialEq)]
pub struct ArgError(pub String);

impl fmt::Display for ArgError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ArgError {}

fn level(s: &str) -> Result<log::LevelFilter, ArgError> {
    match s.to_ascii_lowercase().as_str() {
        "debug" => Ok(log::LevelFilter::Debug),
        "info" => Ok(log::LevelFilter::Info),
        "warn" | "warning" => Ok(log::LevelFilter::Warn),
        "error" => Ok(log::LevelFilter::Error),
        "fatal" => Ok(log::LevelFilter::Error),
        "unset" => Ok(log::LevelFilter::Info),
        other => Err(ArgError(format!(
            "--log-level: '{other}' is not a level; expected debug, info, warn, error or fatal"
        ))),
    }
}

fn valid_namespace(ns: &str) -> bool {
    ns.starts_with('/')
        && (ns == "/"
            || ns[1..].split('/').all(|t| {
                !t.is_empty()
                    && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                    && !t.starts_with(|c: char| c.is_ascii_digit())
                    && !t.contains("__")
            }))
}

fn valid_node_name(n: &str) -> bool {
    !n.is_empty()
        && n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        && !n.starts_with(|c: char| c.is_ascii_digit())
        && !n.contains("__")
}

impl RosArgs {
    /// Parses the arguments after the program name.
    pub fn parse<I: IntoIterator<Item = String>>(args: I) -> Result<RosArgs, ArgError> {
        let mut out = RosArgs::default();
        let mut it = args.into_iter().peekable();
        let mut in_ros = false;
        while let Some(a) = it.next() {
            if !in_ros {
                if a == "--ros-args" {
                    in_ros = true;
                } else {
                    out.program.push(a);
                }
                continue;
            }
            let mut value = |flag: &str| {
                it.next()
                    .ok_or_else(|| ArgError(format!("{flag} needs a value")))
            };
            match a.as_str() {
                "--" => in_ros = false,
                "--ros-args" => {}
                "-r" | "--remap" => {
                    let v = value(&a)?;
                    out.add_remap(&v)?;
                }
                "-p" | "--param" => {
                    let v = value(&a)?;
                    let (name, val) = v.split_once(":=").ok_or_else(|| {
                        ArgError(format!("-p {v}: expected name:=value (e.g. -p trigger.eps:=0.01)"))
                    })?;
                    if name.is_empty() {
                        return Err(ArgError(format!("-p {v}: empty parameter name")));
                    }
                    let pv = ParamValue::parse_cli(name, val).map_err(|e| ArgError(e.to_string()))?;
                    out.params.push((name.to_string(), pv));
                }
                "--params-file" => {
                    let v = value(&a)?;
                    out.params_files.push(PathBuf::from(v));
                }
                "--log-level" => {
                    let v = value(&a)?;
                    match v.split_once(":=") {
                        Some((logger, l)) => out.logger_levels.push((logger.to_string(), level(l)?)),
                        None => out.log_level = Some(level(&v)?),
                    }
                }
                "-e" | "--enclave" => {
                    value(&a)?;
                }
                "--disable-rosout-logs" | "--enable-rosout-logs" | "--disable-stdout-logs"
                | "--enable-stdout-logs" | "--disable-external-lib-logs" | "--enable-external-lib-logs" => {}
                other => {
                    return Err(ArgError(format!(
                        "unknown ROS argument '{other}'; expected -r/--remap, -p/--param, --params-file, --log-level, -e/--enclave or --"
                    )))
                }
            }
        }
        Ok(out)
    }

    fn add_remap(&mut self, v: &str) -> Result<(), ArgError> {
        let (lhs, to) = v.split_once(":=").ok_or_else(|| {
            ArgError(format!(
                "-r {v}: expected from:=to (e.g. -r __ns:=/follower_1)"
            ))
        })?;
        let (node, from) = match lhs.split_once(':') {
            Some((n, f)) if !n.is_empty() => (Some(n.to_string()), f),
            _ => (None, lhs),
        };
        if from.is_empty() || to.is_empty() {
            return Err(ArgError(format!("-r {v}: empty name in remapping")));
        }
        match from {
            "__ns" => {
                let ns = if to.starts_with('/') {
                    to.to_string()
                } else {
                    format!("/{to}")
                };
                let ns = if ns.len() > 1 {
                    ns.trim_end_matches('/').to_string()
                } else {
                    ns
                };
                if !valid_namespace(&ns) {
                    return Err(ArgError(format!("-r {v}: '{to}' is not a valid namespace")));
                }
                self.namespace = Some(ns);
            }
            "__node" | "__name" => {
                if !valid_node_name(to) {
                    return Err(ArgError(format!("-r {v}: '{to}' is not a valid node name")));
                }
                self.node_name = Some(to.to_string());
            }
            _ => self.remaps.push(Remap {
                node,
                from: from.to_string(),
                to: to.to_string(),
            }),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(s: &str) -> Result<RosArgs, ArgError> {
        RosArgs::parse(s.split_whitespace().map(String::from))
    }

    #[test]
    fn full_set() {
        let a = p("--quiet --ros-args --params-file s.yaml -p trigger.eps:=0.01 -p agent:=3 -r __ns:=/follower_3 -r __node:=observer -r output:=/x/y -r observer:estimate:=est --log-level warn --log-level rcl:=debug").unwrap();
        assert_eq!(a.program, vec!["--quiet"]);
        assert_eq!(a.params_files, vec![PathBuf::from("s.yaml")]);
        assert_eq!(
            a.params[0],
            ("trigger.eps".into(), ParamValue::Double(0.01))
        );
        assert_eq!(a.params[1], ("agent".into(), ParamValue::Integer(3)));
        assert_eq!(a.namespace.as_deref(), Some("/follower_3"));
        assert_eq!(a.node_name.as_deref(), Some("observer"));
        assert_eq!(
            a.remaps[0],
            Remap {
                node: None,
                from: "output".into(),
                to: "/x/y".into()
            }
        );
        assert_eq!(
            a.remaps[1],
            Remap {
                node: Some("observer".into()),
                from: "estimate".into(),
                to: "est".into()
            }
        );
        assert_eq!(a.log_level, Some(log::LevelFilter::Warn));
        assert_eq!(a.logger_levels[0].0, "rcl");
    }

    #[test]
    fn errors_say_what_is_wrong() {
        for (args, says) in [
            ("--ros-args -p x", "name:=value"),
            ("--ros-args -p", "needs a value"),
            ("--ros-args --frob", "unknown ROS argument"),
            ("--ros-args -r __ns:=/a//b", "namespace"),
            ("--ros-args -r __node:=9x", "node name"),
            ("--ros-args --log-level loud", "level"),
            ("--ros-args -r nothing", "from:=to"),
        ] {
            assert!(p(args).unwrap_err().0.contains(says), "{args}");
        }
    }

    #[test]
    fn double_dash_returns_to_program_args() {
        let a = p("--ros-args -p a:=1 -- --mine").unwrap();
        assert_eq!(a.program, vec!["--mine"]);
    }
}
