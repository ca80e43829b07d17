//! Running a node: as its own process (`node_main`), or many in one
//! process on one shared Context (`spawn_in`, the launcher's container).

use std::cell::RefCell;
use std::future::Future;
use std::pin::Pin;
use std::process::ExitCode;
use std::rc::Rc;
use std::sync::Arc;

use ros2_client::Context;
use tokio::sync::watch;

use crate::setup::{NodeSetup, Role};

/// `pub fn run(ctx, setup, stop) -> NodeFuture` of a node whose body is
/// generic over the model's padded dimension `D` (its value `d`): picks
/// the dimension for the scenario (`ftc_params::dispatch`) and boxes the
/// body, an `async` block returning `Result<(), String>`:
///
/// ```ignore
/// ftc_rosnode::dim_node! {
///     pub fn run<D>(ctx, setup, stop, d) { ... }
/// }
/// ```
#[macro_export]
macro_rules! dim_node {
    ($(#[$m:meta])* $vis:vis fn $run:ident<$D:ident>($ctx:ident, $setup:ident, $stop:ident, $d:ident) $body:block) => {
        $(#[$m])*
        $vis fn $run(
            ctx: ::ros2_client::Context,
            setup: $crate::setup::NodeSetup,
            stop: ::tokio::sync::watch::Receiver<bool>,
        ) -> $crate::run::NodeFuture {
            async fn body<$D: ::nalgebra::Dim + Copy + 'static>(
                $ctx: ::ros2_client::Context,
                $setup: $crate::setup::NodeSetup,
                $stop: ::tokio::sync::watch::Receiver<bool>,
                $d: $D,
            ) -> Result<(), String>
            where
                ::nalgebra::DefaultAllocator:
                    ::nalgebra::allocator::Allocator<$D, $D> + ::nalgebra::allocator::Allocator<$D>,
            $body
            struct V(
                ::ros2_client::Context,
                $crate::setup::NodeSetup,
                ::tokio::sync::watch::Receiver<bool>,
            );
            impl ::ftc_params::DimVisitor for V {
                type Output = $crate::run::NodeFuture;
                fn visit<D: ::nalgebra::Dim + Copy + Send + Sync + 'static>(
                    self,
                    d: D,
                ) -> $crate::run::NodeFuture
                where
                    ::nalgebra::DefaultAllocator:
                        ::nalgebra::allocator::Allocator<D, D> + ::nalgebra::allocator::Allocator<D>,
                {
                    Box::pin(body(self.0, self.1, self.2, d))
                }
            }
            let max = setup.scenario.dims.max_dim();
            ::ftc_params::dispatch(max, V(ctx, setup, stop))
        }
    };
}

/// A node's body: runs until its last step, or until `stop` turns true.
pub type NodeFuture = Pin<Box<dyn Future<Output = Result<(), String>>>>;
pub type NodeFn = fn(Context, NodeSetup, watch::Receiver<bool>) -> NodeFuture;

/// The single-threaded tokio runtime a node process (or the launcher)
/// runs on; exit code 1 with a message if it cannot start.
pub fn runtime() -> Result<tokio::runtime::Runtime, ExitCode> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| {
            eprintln!("error: cannot start the async runtime: {e}");
            ExitCode::from(1)
        })
}

/// Initialises stderr logging once per process (RUST_LOG overrides).
pub fn init_logging(level: log::LevelFilter) {
    init_logging_to(level, None);
}

/// As [`init_logging`], into `file` instead of standard error (a
/// container's nodes: `logs/container.log`).
pub fn init_logging_to(level: log::LevelFilter, file: Option<std::fs::File>) {
    let mut b = env_logger::Builder::new();
    if let Some(f) = file {
        b.target(env_logger::Target::Pipe(Box::new(f)));
    }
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
    let rt = match runtime() {
        Ok(rt) => rt,
        Err(code) => return code,
    };
    let result = rt.block_on(async move {
        let ctx = crate::context()?;
        let (tx, rx) = watch::channel(false);
        tokio::spawn(async move {
            wait_for_signal().await;
            let _ = tx.send(true);
        });
        let local = tokio::task::LocalSet::new();
        // `ctx` outlives the body: the flush needs the participant.
        local
            .run_until(flushed(body(ctx.clone(), setup, rx), FLUSH_WAIT))
            .await
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// How long a node, once its body has ended, waits for its readers to
/// acknowledge what it published (all writers at once).
pub const FLUSH_WAIT: std::time::Duration = std::time::Duration::from_secs(3);

/// A writer that can wait for its readers' acknowledgements.
pub trait Flush {
    /// The topic, for the log.
    fn topic(&self) -> &str;
    /// Resolves once every matched reliable reader has acknowledged
    /// everything written so far.
    fn acknowledged(&self) -> Pin<Box<dyn Future<Output = ()> + '_>>;
}

tokio::task_local! {
    static WRITERS: Rc<RefCell<Vec<Arc<dyn Flush>>>>;
}

/// Called by every suite publisher (`bus::Pub`): inside [`flushed`], the
/// writer is kept until its samples are acknowledged; outside, nothing.
pub(crate) fn register_writer(w: Arc<dyn Flush>) {
    let _ = WRITERS.try_with(|v| v.borrow_mut().push(w));
}

/// Runs a node's body, then waits (at most `max_wait`) until every
/// reliable reader has acknowledged what the body's publishers sent.
/// Without it a node that exits right after its last step leaves a reader
/// that lost a datagram of that step (the recorder on a loaded machine)
/// without the repair: the sample is gone with the writer. The caller must
/// keep the node's `Context` alive until this returns.
pub async fn flushed<F: Future>(body: F, max_wait: std::time::Duration) -> F::Output {
    let reg: Rc<RefCell<Vec<Arc<dyn Flush>>>> = Rc::default();
    let out = WRITERS.scope(reg.clone(), body).await;
    let writers = std::mem::take(&mut *reg.borrow_mut());
    let waits = futures::future::join_all(writers.iter().map(|w| w.acknowledged()));
    if tokio::time::timeout(max_wait, waits).await.is_err() {
        use futures::FutureExt;
        let left: Vec<&str> = writers
            .iter()
            .filter(|w| w.acknowledged().now_or_never().is_none())
            .map(|w| w.topic())
            .collect();
        log::warn!(
            "leaving with samples not acknowledged after {:?} on {left:?} (a reader may be gone)",
            max_wait
        );
    }
    out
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
