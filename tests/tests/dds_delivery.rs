//! DDS delivery semantics the suite relies on, checked on the DDS stack
//! it ships (the patched RustDDS in third_party/): two participants in
//! this process, each in the test's own domain.

use std::time::{Duration, Instant};

use ftc_msgs::ftc_msgs::StepDone;
use ftc_rosnode::host::{create_publisher, create_subscription, create_subscription_keeping};
use ftc_rosnode::topics::QosClass;
use ftc_tests::domain;
use futures::StreamExt;
use ros2_client::{Context, Node, NodeName, NodeOptions};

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

/// A reliable reader keeps what it received from a writer that has left:
/// the application may read it later. (Upstream RustDDS forgot the
/// writer's reliable-delivery marker when the writer went away, so every
/// sample the application had not read yet could never be read: the
/// recorder, slower than the control nodes, lost the last steps of a
/// topic whose node had already exited.)
#[test]
fn samples_of_a_writer_that_has_left_stay_readable() {
    let d = domain();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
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
            let deadline = Instant::now() + Duration::from_secs(30);
            while p.get_subscription_count(&wnode) == 0 {
                assert!(Instant::now() < deadline, "no match within 30 s");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            for k in 0..N {
                p.publish(StepDone {
                    step: k,
                    ..Default::default()
                })
                .unwrap();
            }
            // Every sample is in the reader's cache (acknowledged) before
            // the writer leaves; the application has read none of them.
            tokio::time::timeout(Duration::from_secs(10), p.async_wait_for_acknowledgments())
                .await
                .expect("acknowledged within 10 s")
                .unwrap();
        }
        // The writer's participant is gone; give the reader time to notice.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        let mut got = Vec::new();
        while let Ok(Some(Ok((m, _)))) =
            tokio::time::timeout(Duration::from_millis(500), stream.next()).await
        {
            got.push(m.step);
        }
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
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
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
        let deadline = Instant::now() + Duration::from_secs(30);
        for (p, n) in pubs.iter().zip(&wnodes) {
            while p.get_subscription_count(n) == 0 {
                assert!(Instant::now() < deadline, "no match within 30 s");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
        for p in &pubs {
            tokio::time::timeout(Duration::from_secs(20), p.async_wait_for_acknowledgments())
                .await
                .expect("acknowledged within 20 s")
                .unwrap();
        }
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        let mut got = std::collections::BTreeMap::<String, Vec<u64>>::new();
        while let Ok(Some(Ok((m, _)))) =
            tokio::time::timeout(Duration::from_millis(500), stream.next()).await
        {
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
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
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
        let deadline = Instant::now() + Duration::from_secs(30);
        while sub.get_publisher_count(&rnode) < WRITERS {
            assert!(
                Instant::now() < deadline,
                "not every writer matched within 30 s"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        for (w, p) in pubs.iter().enumerate() {
            for k in 0..EACH {
                let mut m = DiagnosticArray::default();
                m.header.frame_id = format!("{w}/{k}");
                p.publish(m).unwrap();
            }
        }
        for p in &pubs {
            tokio::time::timeout(Duration::from_secs(20), p.async_wait_for_acknowledgments())
                .await
                .expect("acknowledged within 20 s")
                .unwrap();
        }
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        let mut got = std::collections::BTreeSet::new();
        while let Ok(Some(Ok((m, _)))) =
            tokio::time::timeout(Duration::from_millis(500), stream.next()).await
        {
            got.insert(m.header.frame_id);
        }
        assert_eq!(got.len(), WRITERS * EACH, "samples read of the burst");
    });
}
