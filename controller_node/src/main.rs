//! `controller_node`: one follower's consensus fault-tolerant controller as a ROS 2 node.
//!
//! controller_node --ros-args --params-file SCENARIO.yaml -r __ns:=/follower_1 ...

fn main() -> std::process::ExitCode {
    ftc_rosnode::run::node_main(ftc_rosnode::Role::Controller, controller_node::node::run)
}
