//! Running a node: as its own process (`node_main`), or many in one
//! process on one shared Context (`spawn_in`, the launcher's container).

use std::future::Future;
use std::pin::Pin;
use std::process::ExitCode;

use ros2_client::Context;
use tokio::sync::watch;

use crate::setup::{NodeSetup, Role};

/// A node's body: runs until its last step, or until `stop` turns true.
pub type NodeFuture = Pin<Box<dyn Future<Output = Result<(), String>>>>;
pub type NodeFn = fn(Context, NodeSetup, watch::Receiver<bool>) -> NodeFuture;

/// Initialises stderr logging once per process (RUST_LOG overrides).
pub fn init_logging(level: log::LevelFilter) {
    let mut b = env_logger::Builder::new();
    b.filter_level(level);
    // RustDDS is chatty at info.
    b.filter_module("rustdds", log::LevelFilter::Warn);
    // Its shutdown (participant dropped after its event loop) logs spurious errors.
    b.filter_module("rustdds::dds::pubsub", log::LevelFilter::Off);
    b.filter_module("ros2_client", log::LevelFilter::Error);
    if let Ok(s) = std::env::var("RUST_LOG") {
        b.parse_filters(&s);
    }
    let _ = b.try_init();
}

/// `main` of a node binary: parse the ROS arguments (exit 2 on a bad
/// one), join the domain, run the node until its last step, SIGINT or
/// SIGTERM (exit 0), or a failure (exit 1).
pub fn node_main(role: Role, body: NodeFn) -> ExitCode {
    ftc_params::fpu::flush_subnormals_to_zero();
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let setup = match NodeSetup::from_args(role, argv) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    init_logging(setup.log_level);
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    let result = rt.block_on(async move {
        let ctx = crate::context()?;
        let (tx, rx) = watch::channel(false);
        tokio::spawn(async move {
            wait_for_signal().await;
            let _ = tx.send(true);
        });
        let local = tokio::task::LocalSet::new();
        local.run_until(body(ctx, setup, rx)).await
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// SIGINT or SIGTERM.
pub async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut term = match signal(SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => return std::future::pending().await,
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Whether `stop` has turned true (or its sender is gone).
pub async fn stopped(stop: &mut watch::Receiver<bool>) {
    loop {
        if *stop.borrow() {
            return;
        }
        if stop.changed().await.is_err() {
            // No sender: nobody will ask us to stop.
            return std::future::pending().await;
        }
    }
}

/// After the last step: keep the node alive briefly so reliable samples
/// and the final diagnostics reach their readers.
pub async fn linger(stop: &mut watch::Receiver<bool>) {
    tokio::select! {
        _ = tokio::time::sleep(std::time::Duration::from_millis(500)) => {},
        _ = stopped(stop) => {},
    }
}
