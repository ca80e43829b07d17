//! `recorder_node`: records topics into a rosbag2 bag directory (MCAP).
//!
//! recorder_node --ros-args --params-file SCENARIO.yaml -p output_dir:=DIR [-p record_regex:='/follower_1/.*']

fn main() -> std::process::ExitCode {
    ftc_rosnode::run::node_main(ftc_rosnode::Role::Recorder, recorder_node::node::run)
}
