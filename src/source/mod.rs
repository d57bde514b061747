//! Frame and cloud sources: recordings (ROS 1 and ROS 2 bags as librealsense writes them,
//! the plain directory format), their camera description and images, and synthetic data with ground
//! truth. [`frame::open`] tells a recording's kind from its content.

pub mod bag;
pub mod camera_file;
pub mod db3;
pub mod dir;
pub mod frame;
pub mod image;
pub mod live;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod repeat;
pub mod retry;
pub mod synth;

pub use frame::{ColorImage, FrameSource, RgbdFrame, SourceError, StreamInfo, open};
