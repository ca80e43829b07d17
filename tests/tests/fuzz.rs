//! Property-based fuzzing, bounded (a fixed number of cases, so it runs in
//! CI): the scenario parser, the ROS argument parser and message decoding
//! never panic on arbitrary input; they accept or refuse it.

use std::sync::OnceLock;

use ftc_params::{ParamFile, ParamMap, Scenario};
use ftc_rosnode::args::RosArgs;
use ftc_rosnode::setup::{NodeSetup, Role};
use proptest::prelude::*;

fn paper_text() -> &'static str {
    static T: OnceLock<String> = OnceLock::new();
    T.get_or_init(|| std::fs::read_to_string(ftc_tests::repo().join("params/paper.yaml")).unwrap())
}

fn load(text: &str) -> Result<Scenario, ftc_params::ParamError> {
    ParamFile::parse(text, "fuzz").and_then(|f| Scenario::from_file(&f, &ParamMap::new()))
}

const TOKENS: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "-1e308",
    ".nan",
    ".inf",
    "-.inf",
    "[]",
    "[1]",
    "[[1]]",
    "{}",
    "~",
    "true",
    "abc",
    "\"\"",
    "18446744073709551616",
    "9223372036854775807",
    "-0.0",
    "1e-320",
    "[1, x]",
    "{a: 1}",
    "&a",
    "*a",
    "!!str 1",
    ":",
];

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Arbitrary bytes as a scenario file.
    #[test]
    fn scenario_parser_never_panics_on_noise(s in "\\PC{0,400}") {
        let _ = load(&s);
    }

    /// The paper's scenario with one value replaced by a nasty token.
    #[test]
    fn scenario_parser_never_panics_on_mutations(line in 0usize..200, tok in 0usize..TOKENS.len()) {
        let text = paper_text();
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        let i = line % lines.len();
        if let Some((k, _)) = lines[i].clone().split_once(':') {
            lines[i] = format!("{k}: {}", TOKENS[tok]);
        } else {
            lines[i] = TOKENS[tok].to_string();
        }
        let _ = load(&lines.join("\n"));
    }

    /// Arbitrary argument vectors for every node role.
    #[test]
    fn ros_argument_parser_never_panics(args in proptest::collection::vec(
        prop_oneof![
            Just("--ros-args".to_string()), Just("-p".to_string()), Just("-r".to_string()),
            Just("--params-file".to_string()), Just("--log-level".to_string()), Just("--".to_string()),
            Just("agent:=1".to_string()), Just("__ns:=/follower_1".to_string()), Just("__node:=x".to_string()),
            Just("trigger.eps:=[1,".to_string()), Just("a:=b:=c".to_string()), Just(":=".to_string()),
            "\\PC{0,20}",
        ], 0..12)) {
        let _ = RosArgs::parse(args.clone());
        for role in [Role::Agent, Role::Observer, Role::Controller, Role::Netsim, Role::Recorder] {
            let _ = NodeSetup::from_args(role, args.clone());
        }
    }

    /// Arbitrary bytes decoded as every message type (what a rogue
    /// publisher can send): refused or decoded, never a panic or an abort.
    #[test]
    fn message_decoding_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        use ftc_msgs::ftc_msgs::*;
        use ros2_client::dds::rustdds::cdr_encoding::from_bytes;
        type Le = byteorder::LittleEndian;
        let _ = from_bytes::<AgentOutput, Le>(&bytes);
        let _ = from_bytes::<AgentState, Le>(&bytes);
        let _ = from_bytes::<Estimate, Le>(&bytes);
        let _ = from_bytes::<TriggerPacket, Le>(&bytes);
        let _ = from_bytes::<TriggerStatus, Le>(&bytes);
        let _ = from_bytes::<ControlSequence, Le>(&bytes);
        let _ = from_bytes::<PacketDelivery, Le>(&bytes);
        let _ = from_bytes::<ControlDelivery, Le>(&bytes);
        let _ = from_bytes::<LinkStatsArray, Le>(&bytes);
        let _ = from_bytes::<StepDone, Le>(&bytes);
        let _ = from_bytes::<FaultCommand, Le>(&bytes);
    }

    /// Decoded but hostile values (lengths, NaN, far steps) go through the
    /// nodes' checks without a panic, and bad ones are refused.
    #[test]
    fn message_checks_refuse_bad_values(v in proptest::collection::vec(prop_oneof![any::<f64>(), Just(f64::NAN), Just(f64::INFINITY)], 0..6), step in any::<u64>(), next in 0u64..1_000_000) {
        use ftc_rosnode::validate;
        let r = validate::vector(&v, 2);
        if v.len() != 2 || v.iter().any(|x| !x.is_finite()) {
            prop_assert!(r.is_err());
        } else {
            prop_assert!(r.is_ok());
        }
        let s = validate::step(step, next);
        prop_assert_eq!(s.is_err(), step >= next + validate::FUTURE_WINDOW);
    }
}
