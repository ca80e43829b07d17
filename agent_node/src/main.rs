//! `agent_node`: one agent (leader or follower) as a ROS 2 node.
//!
//! agent_node --ros-args --params-file SCENARIO.yaml -r __ns:=/follower_1 [-p mode:=realtime] ...

fn main() -> std::process::ExitCode {
    ftc_rosnode::run::node_main(ftc_rosnode::Role::Agent, agent_node::node::run)
}
