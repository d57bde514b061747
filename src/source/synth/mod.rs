//! Synthetic data with ground truth (no public RGB-D data of tea buds exists).

pub mod boxes;
pub mod clouds;
pub mod scene;
pub mod shoot;
pub mod style;
