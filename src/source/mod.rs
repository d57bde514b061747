//! Frame and cloud sources: recordings' files (camera description, depth images) and
//! synthetic data with ground truth.

pub mod camera_file;
pub mod image;
pub mod synth;
