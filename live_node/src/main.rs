//! `live_node`: the live view, a Foxglove WebSocket server of the graph's topics.
//!
//! live_node --ros-args --params-file SCENARIO.yaml [-p live_address:=127.0.0.1:8765]

fn main() -> std::process::ExitCode {
    ftc_rosnode::run::node_main(ftc_rosnode::Role::Live, live_node::node::run)
}
