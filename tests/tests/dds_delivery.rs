//! DDS delivery semantics the suite relies on, checked on the DDS stack
//! it ships (the patched RustDDS in third_party/): two participants in
//! this process, each in the test's own domain.

use std::time::{Duration, Instant};

use ftc_msgs::ftc_msgs::StepDone;
use ftc_rosnode::host::{create_publisher, create_subscription};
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
