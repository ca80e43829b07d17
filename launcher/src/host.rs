//! `ftc host`: several suite nodes in one process, on one DDS participant
//! (what `ftc launch --group agent` runs for each agent: its agent,
//! observer and controller). Each node has the command line its own binary
//! would take; the nodes are the same nodes (names, namespaces,
//! parameters, topics) as in their own processes. Between them the
//! messages go through the in-process bus (`ftc_rosnode::bus`), for the
//! topics whose every publisher is here; everything also goes out on DDS
//! for the rest of the graph.
//!
//! ```text
//! ftc host --node agent_node --ros-args --params-file S.yaml -r __ns:=/follower_1 -p agent:=1 \
//!          --node observer_node --ros-args --params-file S.yaml -r __ns:=/follower_1 -p agent:=1
//! ```
//!
//! `ftc launch` also runs a single node as `ftc host --node BINARY ...`
//! when BINARY is not next to it (`ftc` installed alone with `cargo
//! install --path launcher`).
//!
//! Exit codes as a node binary: 0 once every node has finished (or on
//! SIGINT/SIGTERM), 1 if a node failed (the others are stopped: a launcher
//! that respawns the process brings all of them back), 2 on a bad argument.
//! The live view is the exception: its failure is logged and printed, and
//! the other nodes go on (it must not stop the recorder it is hosted by).

use std::process::ExitCode;

use clap::Args;
use ftc_params::agent_namespace;
use ftc_rosnode::setup::{NodeSetup, Role};
use ftc_rosnode::topics;
use tokio::sync::watch;

use crate::launch::{node_fn, role_of_binary};

#[derive(Args)]
pub struct HostArgs {
    /// The nodes, each as `--node BINARY ARGS...`: BINARY one of
    /// agent_node, observer_node, controller_node, netsim_node,
    /// recorder_node, live_node; ARGS its command line (`--ros-args ...`).
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        required = true,
        value_name = "--node BINARY ARGS"
    )]
    pub nodes: Vec<String>,
}

/// The marker that starts a node's command line.
pub const NODE: &str = "--node";

/// `--node B ARGS --node B2 ARGS2 ...` as (role, arguments) pairs.
pub fn split(words: &[String]) -> Result<Vec<(Role, Vec<String>)>, String> {
    let mut out: Vec<(Role, Vec<String>)> = Vec::new();
    let mut it = words.iter().peekable();
    while let Some(w) = it.next() {
        if w != NODE {
            return Err(format!("expected {NODE} BINARY ..., found '{w}'"));
        }
        let b = it
            .next()
            .ok_or_else(|| format!("{NODE} needs a node binary"))?;
        let role = role_of_binary(b).ok_or_else(|| {
            format!("{NODE} {b}: not a node binary (agent_node, observer_node, controller_node, netsim_node, recorder_node, live_node)")
        })?;
        let mut args = Vec::new();
        while let Some(a) = it.next_if(|a| *a != NODE) {
            args.push(a.clone());
        }
        out.push((role, args));
    }
    if out.is_empty() {
        return Err(format!("no node: give {NODE} BINARY ARGS at least once"));
    }
    Ok(out)
}

/// The topics every publisher of which is one of these nodes: what the
/// bus may carry between them (agent: output, state; observer: estimate,
/// trigger, packet; controller: control; relay: the deliveries).
pub fn own_topics(setups: &[NodeSetup]) -> Vec<String> {
    let mut out = Vec::new();
    for s in setups {
        let names: Vec<String> = match s.role {
            Role::Agent => vec![topics::OUTPUT.into(), topics::STATE.into()],
            Role::Observer => vec![
                topics::ESTIMATE.into(),
                topics::TRIGGER.into(),
                topics::PACKET.into(),
            ],
            Role::Controller => vec![topics::CONTROL.into()],
            Role::Netsim => (1..=s.scenario.dims.followers)
                .flat_map(|i| {
                    let ns = agent_namespace(i);
                    [
                        format!("{ns}/{}", topics::PACKETS_IN),
                        format!("{ns}/{}", topics::CONTROL_IN),
                    ]
                })
                .collect(),
            Role::Recorder | Role::Live => Vec::new(),
        };
        for n in names {
            out.push(ftc_rosnode::names::resolve(
                &n,
                &s.namespace,
                &s.name,
                &s.remaps,
            ));
        }
    }
    out
}

/// Runs `ftc host`.
pub fn run(a: HostArgs) -> ExitCode {
    ftc_params::fpu::flush_subnormals_to_zero();
    let nodes = match split(&a.nodes) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let mut setups = Vec::new();
    for (role, args) in nodes {
        match NodeSetup::from_args(role, args) {
            Ok(s) => setups.push(s),
            Err(e) => {
                eprintln!("error: {}: {e}", role.default_name());
                return ExitCode::from(2);
            }
        }
    }
    let mut fqns: Vec<String> = setups.iter().map(|s| s.fqn()).collect();
    fqns.sort();
    if let Some(w) = fqns.windows(2).find(|w| w[0] == w[1]) {
        eprintln!("error: node {} given twice", w[0]);
        return ExitCode::from(2);
    }
    let level = setups
        .iter()
        .map(|s| s.log_level)
        .max()
        .unwrap_or(log::LevelFilter::Info);
    ftc_rosnode::run::init_logging(level);
    let rt = match ftc_rosnode::run::runtime() {
        Ok(rt) => rt,
        Err(code) => return code,
    };
    let local = tokio::task::LocalSet::new();
    match rt.block_on(local.run_until(host(setups))) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// The nodes on one participant until every one has finished, one has
/// failed (the others are then stopped, unless it was the live view) or a
/// signal.
async fn host(setups: Vec<NodeSetup>) -> Result<(), String> {
    ftc_rosnode::bus::enable_only(own_topics(&setups));
    // No `bus::set_participant` here: with `enable_only` every message
    // also goes out on DDS, so no publish asks the discovery database
    // which readers are remote, and the thread that reads it every 200 ms
    // (all the graph's readers, cloned) would be work for nothing: about
    // a tenth of the CPU of a 32-follower `--group agent` graph.
    let ctx = ftc_rosnode::context()?;
    let (tx, rx) = watch::channel(false);
    let tx = std::rc::Rc::new(tx);
    let on_signal = tx.clone();
    tokio::task::spawn_local(async move {
        ftc_rosnode::run::wait_for_signal().await;
        let _ = on_signal.send(true);
    });
    let mut tasks = Vec::new();
    for s in setups {
        let (fqn, role) = (s.fqn(), s.role);
        let fut = node_fn(s.role)(ctx.clone(), s, rx.clone());
        let h =
            tokio::task::spawn_local(ftc_rosnode::run::flushed(fut, ftc_rosnode::run::FLUSH_WAIT));
        tasks.push((fqn, role, h));
    }
    let mut failure = None;
    let mut pending: futures::stream::FuturesUnordered<_> = tasks
        .into_iter()
        .map(|(fqn, role, h)| async move { (fqn, role, h.await) })
        .collect();
    use futures::StreamExt;
    while let Some((fqn, role, r)) = pending.next().await {
        let err = match r {
            Ok(Ok(())) => continue,
            Ok(Err(e)) => format!("{fqn} failed: {e}"),
            Err(e) => format!("{fqn} panicked: {e}"),
        };
        if role.only_watches() {
            // The live view: the recorder beside it must go on.
            log::error!("{err}; the other nodes of this process go on without it");
            eprintln!("warning: {err}; the other nodes of this process go on without it");
        } else {
            log::error!("{err}; stopping the other nodes of this process");
            let _ = tx.send(true);
            failure.get_or_insert(err);
        }
    }
    // `ctx` lives until here: the nodes' flushes need the participant.
    drop(ctx);
    match failure {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn only_the_live_views_failure_leaves_the_other_nodes_running() {
        assert!(Role::Live.only_watches());
        for r in [
            Role::Agent,
            Role::Observer,
            Role::Controller,
            Role::Netsim,
            Role::Recorder,
        ] {
            assert!(!r.only_watches(), "{r:?}");
        }
    }

    #[test]
    fn node_command_lines_are_split_at_each_node_marker() {
        let n = split(&words(
            "--node agent_node --ros-args -p agent:=1 --node observer_node --ros-args -r __ns:=/follower_1",
        ))
        .unwrap();
        assert_eq!(n.len(), 2);
        assert_eq!(n[0].0, Role::Agent);
        assert_eq!(n[0].1, words("--ros-args -p agent:=1"));
        assert_eq!(n[1].0, Role::Observer);
        assert!(split(&words("agent_node --ros-args")).is_err());
        assert!(split(&words("--node ftc")).is_err());
        assert!(split(&[]).is_err());
    }
}
