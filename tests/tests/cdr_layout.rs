//! The Rust message types (generated from msgs/msg/*.msg) have the CDR
//! layout rclpy (Jazzy, rmw_fastrtps_cpp) gives the same .msg files: every
//! type, serialized in Rust, is deserialized by rclpy to the same values
//! and serialized back to the same bytes (tests/python/cdr_roundtrip.py).

use ftc_msgs::builtin_interfaces::Time;
use ftc_msgs::ftc_msgs::*;
use ftc_msgs::std_msgs::Header;
use ftc_msgs::RosMsg;
use ftc_tests::{repo, temp_dir};
use serde::Serialize;

fn header(k: u32) -> Header {
    Header {
        stamp: Time {
            sec: 7 + k as i32,
            nanosec: 123_456_789 + k,
        },
        frame_id: format!("follower_{k}"),
    }
}

fn case<M: RosMsg + Serialize>(m: &M) -> (String, serde_json::Value) {
    let mut bytes = vec![0x00, 0x01, 0x00, 0x00];
    bytes.extend(
        ros2_client::dds::rustdds::cdr_encoding::to_vec::<M, byteorder::LittleEndian>(m).unwrap(),
    );
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    (
        M::ros_name(),
        serde_json::json!({"cdr_hex": hex, "json": serde_json::to_value(m).unwrap()}),
    )
}

#[test]
fn every_message_type_round_trips_through_rclpy() {
    let packet = TriggerPacket {
        header: header(1),
        agent: 3,
        stamp_step: 41,
        x_hat: vec![0.1, -2.5e-7],
        f_a_hat: vec![1.0 / 3.0],
        u: vec![-0.0],
        control_stamp: 40,
        control_sequence: vec![0.25, -0.0, 3e-5, 1e300],
    };
    let seq = ControlSequence {
        header: header(2),
        agent: 2,
        generation_step: 99,
        horizon: 3,
        m: 1,
        u: vec![1.5, -1.25, 1e-300, 7.0],
    };
    let link = LinkStats {
        channel: "sensor".into(),
        from_agent: 0,
        to_agent: 1,
        sent: 10,
        dropped: 2,
        duplicated: 1,
        reordered: 3,
        delivered: 9,
        late: 0,
        delay_histogram: vec![0, 4, 3, 2],
    };
    let cases = vec![
        case(&AgentOutput {
            header: header(1),
            step: 5,
            y: vec![0.9, 0.2],
            u: vec![0.5],
            control_stamp: -1,
            control_index: 2,
            control_sequence: vec![-1.5, 2.0],
        }),
        case(&AgentState {
            header: header(2),
            step: u64::MAX - 1,
            x: vec![1.0, -1.0, 3.25],
            f_a: vec![0.0],
            f_s: vec![f64::MIN_POSITIVE],
        }),
        case(&Estimate {
            header: header(3),
            step: 6,
            x_hat: vec![0.25],
            f_a_hat: vec![],
            f_s_hat: vec![2.0, 4.0],
            residual: vec![-1e10],
        }),
        case(&packet),
        case(&TriggerStatus {
            header: header(4),
            step: 8,
            fired: true,
            err_norm: 0.5,
            threshold: 0.75,
            sigma: 0.125,
            silent_steps: 12,
            stall: false,
        }),
        case(&seq),
        case(&PacketDelivery {
            header: header(5),
            step: 42,
            receiver: 3,
            packets: vec![packet.clone(), packet],
            run_token: 0x0123_4567_89ab_cdef,
        }),
        case(&ControlDelivery {
            header: header(6),
            step: 100,
            receiver: 2,
            sequences: vec![seq],
            run_token: u64::MAX - 7,
        }),
        case(&link),
        case(&LinkStatsArray {
            header: header(7),
            step: 3,
            links: vec![link.clone(), link],
        }),
        case(&StepDone {
            header: header(8),
            node: "/follower_1/observer".into(),
            step: StepDone::READY,
            sent: 1,
        }),
        case(&FaultCommand {
            header: header(9),
            agent: 3,
            kind: "actuator".into(),
            component: 0,
            shape: "sine".into(),
            onset: -1,
            end: 250,
            amplitude: 0.5,
            frequency: 0.2,
            phase: 1.0,
            offset: -0.1,
            period: 20,
            duty: 0.5,
            tau: 10.0,
        }),
    ];
    assert_eq!(
        cases.len(),
        std::fs::read_dir(repo().join("msgs/msg")).unwrap().count(),
        "a case per .msg file"
    );
    let obj: serde_json::Map<String, serde_json::Value> = cases.into_iter().collect();
    let file = temp_dir("cdr").join("cases.json");
    std::fs::write(&file, serde_json::Value::Object(obj).to_string()).unwrap();
    let out = ftc_tests::ros_script("cdr_roundtrip.py", &[&file]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.lines().count() >= 12, "{text}");
}
