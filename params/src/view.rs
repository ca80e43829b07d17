//! The two messages every state machine reads without copying: a trigger
//! packet (ftc_msgs/TriggerPacket) and a control sequence
//! (ftc_msgs/ControlSequence), as traits over the node's message types
//! (implemented in `ftc_msgs`) and over the plain structs here (`ftc sim`,
//! the machines' outputs, the tests). The machines' crates depend on this
//! crate only, not on ftc_msgs.
//!
//! A new field of the message: one accessor in the trait, one line in its
//! `impl_*_view!` macro, one field in the plain struct. The rows the agent
//! and the observer publish (and the collector files) are plain structs
//! here too; `ftc_msgs` turns each into its message and back.

/// A trigger packet as a machine reads it (the controller, the relay).
pub trait PacketView {
    fn agent(&self) -> u32;
    fn stamp_step(&self) -> u64;
    fn x_hat(&self) -> &[f64];
    fn f_a_hat(&self) -> &[f64];
    fn u(&self) -> &[f64];
    /// k* of `control_sequence` (read only when that is not empty).
    fn control_stamp(&self) -> i64;
    /// With `control.packet_inputs: sequence`: the sequence the sender held
    /// at the stamp, row-major (tau_bar + 1) x m; else empty.
    fn control_sequence(&self) -> &[f64];
}

/// A control sequence U = [u(k|k) .. u(k + tau_bar|k)] as a machine reads
/// it (the agent, the relay).
pub trait SequenceView {
    fn agent(&self) -> u32;
    fn generation_step(&self) -> u64;
    fn horizon(&self) -> u32;
    fn m(&self) -> u32;
    fn u(&self) -> &[f64];
}

/// A trigger packet (ftc_msgs/TriggerPacket without its header).
#[derive(Debug, Default, PartialEq)]
pub struct Packet {
    pub agent: u32,
    pub stamp_step: u64,
    pub x_hat: Vec<f64>,
    pub f_a_hat: Vec<f64>,
    pub u: Vec<f64>,
    pub control_stamp: i64,
    pub control_sequence: Vec<f64>,
}

/// A control sequence, flat (ftc_msgs/ControlSequence without its header).
#[derive(Debug, Default, PartialEq)]
pub struct Sequence {
    pub agent: u32,
    pub generation_step: u64,
    pub horizon: u32,
    pub m: u32,
    pub u: Vec<f64>,
}

/// y(k) and u(k) (ftc_msgs/AgentOutput without its header).
#[derive(Debug, Default, PartialEq)]
pub struct OutputRow {
    pub step: u64,
    pub y: Vec<f64>,
    pub u: Vec<f64>,
    /// k* of the applied sequence, -1 before any.
    pub control_stamp: i64,
    /// The index into U applied, -1 before any.
    pub control_index: i32,
    /// With `control.packet_inputs: sequence`: that sequence, row-major
    /// (tau_bar + 1) x m; else (and before any) empty.
    pub control_sequence: Vec<f64>,
}

/// The ground truth of step k (ftc_msgs/AgentState without its header).
#[derive(Debug, PartialEq)]
pub struct StateRow {
    pub step: u64,
    pub x: Vec<f64>,
    pub f_a: Vec<f64>,
    pub f_s: Vec<f64>,
}

/// ftc_msgs/Estimate without its header.
#[derive(Debug, PartialEq)]
pub struct EstimateRow {
    pub step: u64,
    pub x_hat: Vec<f64>,
    pub f_a_hat: Vec<f64>,
    pub f_s_hat: Vec<f64>,
    pub residual: Vec<f64>,
}

/// `Clone` field by field, with a `clone_from` that copies into the
/// target's vectors (the derive's allocates a new value and drops the old):
/// a machine's record of what it last sent is rewritten each step in place.
macro_rules! clone_fields {
    ($($t:ident { $($f:ident),* $(,)? })*) => {$(
        impl Clone for $t {
            fn clone(&self) -> Self {
                Self { $($f: self.$f.clone()),* }
            }
            fn clone_from(&mut self, source: &Self) {
                $(self.$f.clone_from(&source.$f);)*
            }
        }
    )*};
}

clone_fields! {
    Packet { agent, stamp_step, x_hat, f_a_hat, u, control_stamp, control_sequence }
    Sequence { agent, generation_step, horizon, m, u }
    OutputRow { step, y, u, control_stamp, control_index, control_sequence }
    StateRow { step, x, f_a, f_s }
    EstimateRow { step, x_hat, f_a_hat, f_s_hat, residual }
}

/// ftc_msgs/TriggerStatus without its header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerRow {
    pub step: u64,
    pub fired: bool,
    pub err_norm: f64,
    pub threshold: f64,
    pub sigma: f64,
    pub silent_steps: u64,
    pub stall: bool,
}

/// `impl PacketView` for a struct with the fields of [`Packet`].
#[macro_export]
macro_rules! impl_packet_view {
    ($t:ty) => {
        impl $crate::view::PacketView for $t {
            fn agent(&self) -> u32 {
                self.agent
            }
            fn stamp_step(&self) -> u64 {
                self.stamp_step
            }
            fn x_hat(&self) -> &[f64] {
                &self.x_hat
            }
            fn f_a_hat(&self) -> &[f64] {
                &self.f_a_hat
            }
            fn u(&self) -> &[f64] {
                &self.u
            }
            fn control_stamp(&self) -> i64 {
                self.control_stamp
            }
            fn control_sequence(&self) -> &[f64] {
                &self.control_sequence
            }
        }
    };
}

/// `impl SequenceView` for a struct with the fields of [`Sequence`].
#[macro_export]
macro_rules! impl_sequence_view {
    ($t:ty) => {
        impl $crate::view::SequenceView for $t {
            fn agent(&self) -> u32 {
                self.agent
            }
            fn generation_step(&self) -> u64 {
                self.generation_step
            }
            fn horizon(&self) -> u32 {
                self.horizon
            }
            fn m(&self) -> u32 {
                self.m
            }
            fn u(&self) -> &[f64] {
                &self.u
            }
        }
    };
}

impl_packet_view!(Packet);
impl_sequence_view!(Sequence);
