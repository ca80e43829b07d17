//! The container's worker threads (`ftc launch --container --threads N`):
//! each runs a single-threaded tokio runtime of its own, and the nodes of
//! one agent (its agent, observer and controller, which talk to each other
//! at every step) on it; the relay, the recorder, the live view and the
//! collector stay on the launcher's thread. The nodes still share the one
//! participant and the bus (its channels are thread-safe), so nothing of
//! the protocol changes: only which thread polls a node's future.
//!
//! A node's future is not `Send` (its ros2-client node and the runner's
//! state live in it), so a worker builds it itself from what [`Job`]
//! carries, as a node process would from its command line.

use std::sync::mpsc as std_mpsc;

use ftc_rosnode::Role;
use ros2_client::Context;
use tokio::sync::{mpsc, oneshot, watch};

/// How a node's task ended: its result, or the panic's message.
pub type TaskEnd = Result<Result<(), String>, String>;

/// What a worker needs to start one node.
struct Job {
    role: Role,
    args: Vec<String>,
    ctx: Context,
    stop: watch::Receiver<bool>,
    done: oneshot::Sender<TaskEnd>,
}

/// The worker threads; dropped, each finishes its nodes and ends.
pub struct Workers {
    jobs: Vec<mpsc::UnboundedSender<Job>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

/// A node running on a worker: its end, once it has come.
pub struct WorkerTask {
    rx: Option<oneshot::Receiver<TaskEnd>>,
    end: Option<TaskEnd>,
}

impl WorkerTask {
    /// Whether the node's task has ended (its end is then kept for
    /// [`take_end`](Self::take_end)).
    pub fn is_finished(&mut self) -> bool {
        if self.end.is_some() {
            return true;
        }
        let Some(rx) = self.rx.as_mut() else {
            return true; // its end was taken
        };
        match rx.try_recv() {
            Ok(end) => {
                self.end = Some(end);
                self.rx = None;
                true
            }
            Err(oneshot::error::TryRecvError::Empty) => false,
            Err(oneshot::error::TryRecvError::Closed) => {
                self.rx = None;
                self.end = Some(Err("its worker thread ended".into()));
                true
            }
        }
    }

    /// The end, once (None while it runs, or once taken).
    pub fn take_end(&mut self) -> Option<TaskEnd> {
        if self.is_finished() {
            self.end.take()
        } else {
            None
        }
    }

    /// Waits for the end (for shutdown; an end already taken: at once).
    pub async fn wait(&mut self) {
        if let Some(rx) = self.rx.take() {
            self.end = Some(
                rx.await
                    .unwrap_or_else(|_| Err("its worker thread ended".into())),
            );
        }
    }
}

impl Workers {
    /// `n` worker threads (at least one).
    pub fn start(n: usize) -> Result<Workers, String> {
        let mut w = Workers {
            jobs: Vec::new(),
            threads: Vec::new(),
        };
        for i in 0..n.max(1) {
            let (tx, rx) = mpsc::unbounded_channel::<Job>();
            // The runtime is built here, so that a failure is the launch's error.
            let (ready_tx, ready_rx) = std_mpsc::channel::<Result<(), String>>();
            let t = std::thread::Builder::new()
                .name(format!("ftc-worker-{i}"))
                .spawn(move || worker(rx, ready_tx))
                .map_err(|e| format!("cannot start worker thread {i}: {e}"))?;
            ready_rx
                .recv()
                .map_err(|_| format!("worker thread {i} ended at start"))??;
            w.jobs.push(tx);
            w.threads.push(t);
        }
        Ok(w)
    }

    pub fn len(&self) -> usize {
        self.jobs.len()
    }

    /// Starts node `fqn` on worker `i % len()`.
    pub fn start_node(
        &self,
        i: usize,
        role: Role,
        fqn: &str,
        args: Vec<String>,
        ctx: &Context,
        stop: &watch::Receiver<bool>,
    ) -> Result<WorkerTask, String> {
        let (done, rx) = oneshot::channel();
        let job = Job {
            role,
            args,
            ctx: ctx.clone(),
            stop: stop.clone(),
            done,
        };
        self.jobs[i % self.jobs.len()]
            .send(job)
            .map_err(|_| format!("{fqn}: its worker thread has ended"))?;
        Ok(WorkerTask {
            rx: Some(rx),
            end: None,
        })
    }
}

/// How long dropping [`Workers`] waits for their nodes to end (they have
/// been asked to stop; each waits at most `FLUSH_WAIT` for its readers).
const JOIN_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

impl Drop for Workers {
    fn drop(&mut self) {
        // Closing the queues ends each worker once its nodes have ended;
        // a worker still busy after JOIN_WAIT is left to the process's exit.
        self.jobs.clear();
        let deadline = std::time::Instant::now() + JOIN_WAIT;
        while self.threads.iter().any(|t| !t.is_finished()) && std::time::Instant::now() < deadline
        {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        for t in self.threads.drain(..) {
            if t.is_finished() {
                let _ = t.join();
            } else {
                log::warn!("a worker thread's nodes had not ended after {JOIN_WAIT:?}");
            }
        }
    }
}

/// A worker: starts the nodes it is sent on its own runtime, each as a
/// task, and ends when the queue is closed and every node has ended.
fn worker(mut jobs: mpsc::UnboundedReceiver<Job>, ready: std_mpsc::Sender<Result<(), String>>) {
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            let _ = ready.send(Err(format!("cannot start a worker's runtime: {e}")));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    let local = tokio::task::LocalSet::new();
    local.block_on(&rt, async {
        while let Some(job) = jobs.recv().await {
            tokio::task::spawn_local(run_job(job));
        }
    });
    // The queue is closed: the nodes still running finish.
    rt.block_on(local);
}

async fn run_job(job: Job) {
    let Job {
        role,
        args,
        ctx,
        stop,
        done,
    } = job;
    // The error without the node's name: the launcher's message gives it
    // ("{fqn} failed: ...").
    let end = match ftc_rosnode::NodeSetup::from_args(role, args) {
        Err(e) => Ok(Err(e)),
        Ok(setup) => {
            let fut = crate::launch::node_fn(role)(ctx, setup, stop);
            let h = tokio::task::spawn_local(ftc_rosnode::run::flushed(
                fut,
                ftc_rosnode::run::FLUSH_WAIT,
            ));
            h.await.map_err(|e| e.to_string())
        }
    };
    let _ = done.send(end);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A node that cannot be set up ends at once with its error; a worker
    /// outlives nothing: dropping the workers joins their threads.
    #[test]
    fn a_node_with_bad_arguments_ends_with_its_error_on_its_worker() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        // A domain of its own (the integration tests take 1..=101).
        let ctx = Context::with_options(ros2_client::ContextOptions::new().domain_id(212))
            .expect("context");
        let (_tx, stop) = watch::channel(false);
        let w = Workers::start(2).unwrap();
        assert_eq!(w.len(), 2);
        let mut t = w
            .start_node(
                3,
                Role::Agent,
                "/follower_9/agent",
                vec!["--ros-args".into(), "-p".into(), "agent:=x".into()],
                &ctx,
                &stop,
            )
            .unwrap();
        rt.block_on(t.wait());
        assert!(t.is_finished());
        match t.take_end() {
            Some(Ok(Err(e))) => assert!(e.contains("--params-file"), "{e}"),
            other => panic!("{other:?}"),
        }
        assert!(t.take_end().is_none(), "the end is given once");
        drop(w);
    }
}
