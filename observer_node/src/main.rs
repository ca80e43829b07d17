//! `observer_node`: one agent's fault observer and event trigger as a ROS 2 node.
//!
//! observer_node --ros-args --params-file SCENARIO.yaml -r __ns:=/follower_1 ...

fn main() -> std::process::ExitCode {
    ftc_rosnode::run::node_main(ftc_rosnode::Role::Observer, observer_node::node::run)
}
