//! Frame and cloud sources. For now: synthetic BL1 clouds with ground truth.

pub mod synth;
