//! Topic names: relative names resolve in the node's namespace, `~/x` in
//! the node's own name, and `-r from:=to` rules (first match wins, as in
//! ROS 2) rewrite the result.

use crate::args::Remap;

/// Resolves `name` for the node `node` in namespace `ns` (no remapping).
pub fn expand(name: &str, ns: &str, node: &str) -> String {
    let base = if ns == "/" { "" } else { ns };
    if name.starts_with('/') {
        name.to_string()
    } else if let Some(rest) = name.strip_prefix("~/") {
        format!("{base}/{node}/{rest}")
    } else if name == "~" {
        format!("{base}/{node}")
    } else {
        format!("{base}/{name}")
    }
}

/// Resolves and remaps a topic name.
pub fn resolve(name: &str, ns: &str, node: &str, remaps: &[Remap]) -> String {
    let full = expand(name, ns, node);
    for r in remaps {
        if r.node.as_deref().is_some_and(|n| n != node) {
            continue;
        }
        if expand(&r.from, ns, node) == full {
            return expand(&r.to, ns, node);
        }
    }
    full
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolution_and_remapping() {
        assert_eq!(
            expand("output", "/follower_1", "agent"),
            "/follower_1/output"
        );
        assert_eq!(expand("~/link_stats", "/", "netsim"), "/netsim/link_stats");
        assert_eq!(expand("/clock", "/leader", "agent"), "/clock");
        let r = vec![
            Remap {
                node: Some("observer".into()),
                from: "estimate".into(),
                to: "est".into(),
            },
            Remap {
                node: None,
                from: "output".into(),
                to: "/elsewhere/out".into(),
            },
        ];
        assert_eq!(
            resolve("output", "/follower_2", "agent", &r),
            "/elsewhere/out"
        );
        assert_eq!(
            resolve("estimate", "/follower_2", "observer", &r),
            "/follower_2/est"
        );
        assert_eq!(
            resolve("estimate", "/follower_2", "agent", &r),
            "/follower_2/estimate"
        );
    }
}
