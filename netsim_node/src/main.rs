//! `netsim_node`: the delay-injecting relay of both channels as a ROS 2 node.
//!
//! netsim_node --ros-args --params-file SCENARIO.yaml [-p mode:=realtime] ...

fn main() -> std::process::ExitCode {
    ftc_rosnode::run::node_main(ftc_rosnode::Role::Netsim, netsim_node::node::run)
}
