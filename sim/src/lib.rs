//! The reference lockstep simulation composing the node cores
