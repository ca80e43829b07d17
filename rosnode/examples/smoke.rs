// Scratch: DDS behaviours the design relies on.
use std::time::{Duration, Instant};

use ftc_msgs::ftc_msgs::StepDone;
use ftc_msgs::rosgraph_msgs::Clock;
use ftc_rosnode::host::{create_publisher, create_subscription};
use ftc_rosnode::topics::QosClass;
use futures::StreamExt;
use ros2_client::{NodeName, NodeOptions};

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let ctx = ftc_rosnode::context().unwrap();
    let mut a = ctx
        .new_node(NodeName::new("/", "a").unwrap(), NodeOptions::new())
        .unwrap();
    let sp = a.spinner().unwrap();
    tokio::spawn(sp.spin());
    let p = create_publisher::<StepDone>(&mut a, "/ftc/x", QosClass::Step).unwrap();
    let t = Instant::now();
    let r = p.publish(StepDone {
        step: 1,
        ..Default::default()
    });
    println!(
        "publish before any reader: {:?} in {:?}",
        r.is_ok(),
        t.elapsed()
    );
    let clk = create_publisher::<Clock>(&mut a, "/clock", QosClass::Clock);
    println!(
        "clock publisher in a spinner's participant: {:?}",
        clk.is_ok()
    );
    // Second participant, late reader.
    let ctx2 = ftc_rosnode::context().unwrap();
    let mut b = ctx2
        .new_node(NodeName::new("/", "b").unwrap(), NodeOptions::new())
        .unwrap();
    let sp = b.spinner().unwrap();
    tokio::spawn(sp.spin());
    let s = create_subscription::<StepDone>(&mut b, "/ftc/x", QosClass::Step).unwrap();
    let t = Instant::now();
    let st = s.async_stream();
    futures::pin_mut!(st);
    match tokio::time::timeout(Duration::from_secs(5), st.next()).await {
        Ok(Some(Ok((m, _)))) => println!("late reader got step {} after {:?}", m.step, t.elapsed()),
        other => println!("late reader: {other:?}"),
    }
    // Round trip latency a -> b.
    let mut n = 0;
    let t = Instant::now();
    for i in 0..200 {
        p.publish(StepDone {
            step: 100 + i,
            ..Default::default()
        })
        .unwrap();
        loop {
            if let Some(Ok((m, _))) = st.next().await {
                if m.step == 100 + i {
                    n += 1;
                    break;
                }
            }
        }
    }
    println!(
        "{n} one-way messages in {:?}: {:?} each",
        t.elapsed(),
        t.elapsed() / 200
    );
}
