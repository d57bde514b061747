//! teabud: onboard perception for a tea-picking robot.
//!
//! From an RGB-D stream, find every tea bud ("one bud and one leaf", BL1) and give the
//! picking arm its 6-DOF pose. The method is Chen et al.'s improved YOLOv5 detector and the
//! Optimal Pose-Vertices Search Method (OPVSM); see `README.md` and `docs/`.
//!
//! Layout follows the dataflow: [`source`] (recordings, synthetic data) -> [`cloud`] (camera
//! model, alignment, extraction of the bud's cloud, filters) -> [`pose`] (OPVSM, PCA
//! baseline) -> [`sink`] (the output schema, JSON Lines, UDP); [`pipeline`] runs the stages
//! on threads joined by bounded channels; [`config`] holds the settings. Algorithm modules
//! are pure.

#![warn(missing_docs)]

pub mod clock;
pub mod cloud;
pub mod config;
pub mod detect;
pub mod eval;
pub mod frame;
pub mod params;
pub mod pipeline;
pub mod pose;
pub mod sink;
pub mod source;
pub mod track;
