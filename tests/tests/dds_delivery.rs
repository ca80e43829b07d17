//! DDS delivery semantics the suite relies on, checked on the DDS stack
//! it ships (the patched RustDDS in third_party/): two participants in
//! this process, each in the test's own domain.

use std::time::{Duration, Instant};

use ftc_msgs::ftc_msgs::StepDone;
use ftc_rosnode::host::{create_publisher, create_subscription, create_subscription_keeping};
use ftc_rosnode::topics::QosClass;
use ftc_tests::domain;
use futures::StreamExt;
use ros2_client::{Context, Node, NodeName, NodeOptions, Publisher, Subscription};

fn context(domain: u16) -> Context {
    let dp = ros2_client::dds::rustdds::DomainParticipantBuilder::new(domain)
        .build()
        .expect("participant");
    Context::from_domain_participant(dp).expect("context")
}

/// A node `/NAME` of `ctx`.
fn node(ctx: &Context, name: &str) -> Node {
    ctx.new_node(NodeName::new("/", name).unwrap(), NodeOptions::new())
        .unwrap()
}

/// Runs a node's spinner on the test's runtime.
fn spin(node: &mut Node) {
    let sp = node.spinner().unwrap();
    tokio::spawn(sp.spin());
}

/// Runs a test's body on a current-thread runtime.
fn run(body: impl std::future::Future<Output = ()>) {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
        .block_on(body)
}

/// Waits until `done()`, failing with "`what` within 30 s" after 30 s.
async fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !done() {
        assert!(Instant::now() < deadline, "{what} within 30 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits until every writer's samples are acknowledged by its readers.
async fn acknowledged<M: serde::Serialize>(pubs: &[Publisher<M>], secs: u64) {
    for p in pubs {
        tokio::time::timeout(
            Duration::from_secs(secs),
            p.async_wait_for_acknowledgments(),
        )
        .await
        .unwrap_or_else(|_| panic!("acknowledged within {secs} s"))
        .unwrap();
    }
}

/// What `sub` has to read, until 500 ms pass without a sample.
async fn read_all<M: 'static + serde::de::DeserializeOwned>(sub: &Subscription<M>) -> Vec<M> {
    let stream = sub.async_stream();
    futures::pin_mut!(stream);
    let mut got = Vec::new();
    while let Ok(Some(Ok((m, _)))) =
        tokio::time::timeout(Duration::from_millis(500), stream.next()).await
    {
        got.push(m);
    }
    got
}

/// A reliable reader keeps what it received from a writer that has left:
/// the application may read it later. (Upstream RustDDS forgot the
/// writer's reliable-delivery marker when the writer went away, so every
/// sample the application had not read yet could never be read: the
/// recorder, slower than the control nodes, lost the last steps of a
/// topic whose node had already exited.)
#[test]
fn samples_of_a_writer_that_has_left_stay_readable() {
    let d = domain();
    run(async {
        let reader_ctx = context(d.id);
        let mut rnode = node(&reader_ctx, "reader");
        let sub = create_subscription::<StepDone>(&mut rnode, "/ftc/t", QosClass::Step).unwrap();
        spin(&mut rnode);
        const N: u64 = 40;
        {
            let writer_ctx = context(d.id);
            let mut wnode = node(&writer_ctx, "writer");
            let p = create_publisher::<StepDone>(&mut wnode, "/ftc/t", QosClass::Step).unwrap();
            spin(&mut wnode);
            wait_until("no match", || p.get_subscription_count(&wnode) > 0).await;
            for k in 0..N {
                p.publish(StepDone {
                    step: k,
                    ..Default::default()
                })
                .unwrap();
            }
            // Every sample is in the reader's cache (acknowledged) before
            // the writer leaves; the application has read none of them.
            acknowledged(std::slice::from_ref(&p), 10).await;
        }
        // The writer's participant is gone; give the reader time to notice.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let got: Vec<u64> = read_all(&sub).await.iter().map(|m| m.step).collect();
        assert_eq!(got, (0..N).collect::<Vec<_>>());
    });
}

/// A reader that joins late gets the transient-local history of every
/// writer of the topic, not only of the last few. A suite topic has no
/// key, so all its writers' samples share one instance, and DDS's
/// keep-last depth is per instance: a reader keeping 64 kept 64 samples of
/// all writers together, and the history of six writers (64 each) arrived
/// in one burst, so most of it was evicted before the application read it.
/// That is how a respawned relay lost the step-done of a step that an
/// observer had already gone past (it republishes only its last): the run
/// stalled (`dds_respawn::killed_relay_comes_back_and_the_run_completes`,
/// about 1 in 15 runs under load). A reader of a topic with `W` writers
/// keeps `W` times the depth ([`QosClass::reader_depth`]).
#[test]
fn a_late_reader_gets_every_writers_history() {
    const WRITERS: usize = 6;
    let depth = QosClass::Step.spec().1 as u64;
    let d = domain();
    run(async {
        // One participant per writer, as one process per node.
        let mut pubs = Vec::new();
        let mut wnodes = Vec::new();
        let mut ctxs = Vec::new();
        for w in 0..WRITERS {
            ctxs.push(context(d.id));
            let mut n = node(&ctxs[w], &format!("writer_{w}"));
            pubs.push(create_publisher::<StepDone>(&mut n, "/ftc/t", QosClass::Step).unwrap());
            spin(&mut n);
            wnodes.push(n);
        }
        // Each writer's history is full (and more was written before it).
        for (w, p) in pubs.iter().enumerate() {
            for k in 0..depth + 10 {
                p.publish(StepDone {
                    node: format!("w{w}"),
                    step: k,
                    ..Default::default()
                })
                .unwrap();
            }
        }
        let reader_ctx = context(d.id);
        let mut rnode = node(&reader_ctx, "reader");
        let sub = create_subscription_keeping::<StepDone>(
            &mut rnode,
            "/ftc/t",
            QosClass::Step,
            QosClass::Step.reader_depth(WRITERS),
        )
        .unwrap();
        spin(&mut rnode);
        // Every writer has delivered its history before the application
        // reads anything (as a relay busy at start-up would).
        wait_until("no match", || {
            pubs.iter()
                .zip(&wnodes)
                .all(|(p, n)| p.get_subscription_count(n) > 0)
        })
        .await;
        acknowledged(&pubs, 20).await;
        let mut got = std::collections::BTreeMap::<String, Vec<u64>>::new();
        for m in read_all(&sub).await {
            got.entry(m.node).or_default().push(m.step);
        }
        // At least the last `depth` of each writer, in order, none missing
        // (a writer may hold and send a few more than its depth).
        let last = depth + 10 - 1;
        for w in 0..WRITERS {
            let steps = got.get(&format!("w{w}")).cloned().unwrap_or_default();
            let first = steps.first().copied().unwrap_or(last + 1);
            assert!(
                first <= last + 1 - depth && steps == (first..=last).collect::<Vec<_>>(),
                "writer {w}'s history as read: {steps:?}"
            );
        }
    });
}

/// A reader of a volatile topic that many writers write at once keeps
/// every sample of the burst: the launcher's /diagnostics reader kept 64
/// in all, and the last arrays of a 195-node graph (one per node, all at
/// the end) were evicted before it read them: "run finished but 0 rows
/// are missing (first: final statistics ...)" (`ftc launch` of 64
/// followers, `--group agent`, lockstep, once in two runs).
#[test]
fn a_burst_from_many_volatile_writers_is_read_in_full() {
    use ftc_msgs::diagnostic_msgs::DiagnosticArray;
    const WRITERS: usize = 40;
    const EACH: usize = 2;
    let d = domain();
    run(async {
        let writer_ctx = context(d.id);
        let mut wnode = node(&writer_ctx, "writers");
        let pubs: Vec<_> = (0..WRITERS)
            .map(|_| {
                create_publisher::<DiagnosticArray>(
                    &mut wnode,
                    "/diagnostics",
                    QosClass::Diagnostics,
                )
                .unwrap()
            })
            .collect();
        spin(&mut wnode);
        // Well into a run: each writer has published 63 arrays before (no
        // reader gets those), as a node does in its first minute. (RustDDS
        // trims a reader's cache to its depth when a sample's sequence
        // number is a multiple of 64.)
        for p in &pubs {
            for _ in 0..63 {
                p.publish(DiagnosticArray::default()).unwrap();
            }
        }
        let reader_ctx = context(d.id);
        let mut rnode = node(&reader_ctx, "reader");
        let sub = create_subscription_keeping::<DiagnosticArray>(
            &mut rnode,
            "/diagnostics",
            QosClass::Diagnostics,
            QosClass::Diagnostics.reader_depth(WRITERS),
        )
        .unwrap();
        spin(&mut rnode);
        wait_until("not every writer matched", || {
            sub.get_publisher_count(&rnode) >= WRITERS
        })
        .await;
        for (w, p) in pubs.iter().enumerate() {
            for k in 0..EACH {
                let mut m = DiagnosticArray::default();
                m.header.frame_id = format!("{w}/{k}");
                p.publish(m).unwrap();
            }
        }
        acknowledged(&pubs, 20).await;
        let got: std::collections::BTreeSet<String> = read_all(&sub)
            .await
            .into_iter()
            .map(|m| m.header.frame_id)
            .collect();
        assert_eq!(got.len(), WRITERS * EACH, "samples read of the burst");
    });
}
