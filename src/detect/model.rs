//! ONNX models: loaded once with a fixed input shape, checked and optimised by tract, then
//! run by tract (planned) or by onnxruntime ([`super::config::Backend`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use tract_onnx::prelude::*;

use super::config::{Backend, Inference};
use super::decode::{OutputShape, ShapeError, parse_names};

/// A model that cannot be used, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file is not a loadable ONNX model.
    #[error("{path}: cannot load the ONNX model: {message}")]
    Load {
        /// The file.
        path: PathBuf,
        /// What tract says.
        message: String,
    },
    /// The input is not an image tensor `[1, 3, H, W]`.
    #[error("{path}: model input {found} is not an image tensor [1, 3, H, W] of f32")]
    Input {
        /// The file.
        path: PathBuf,
        /// What the model declares.
        found: String,
    },
    /// The output is not a YOLO output.
    #[error("{path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// The shape problem.
        source: ShapeError,
    },
    /// Inference failed.
    #[error("inference failed: {0}")]
    Run(String),
    /// The onnxruntime backend asked of a build without it.
    #[error("{path}: this build has no onnxruntime backend (cargo feature `onnxruntime`)")]
    NoOnnxruntime {
        /// The file.
        path: PathBuf,
    },
}

type Plan = Arc<TypedRunnableModel>;

/// What runs a loaded model.
#[derive(Clone)]
enum Runner {
    Tract(Plan),
    #[cfg(feature = "onnxruntime")]
    Ort(Arc<super::ort::Sessions>),
}

/// A YOLO model ready to run. A clone shares the planned model or the sessions (an `Arc`):
/// cheap, and it runs on another thread while the original runs.
#[derive(Clone)]
pub struct Model {
    runner: Runner,
    input: [u32; 2],
    shape: OutputShape,
    names: Vec<String>,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("backend", &self.backend())
            .field("input", &self.input)
            .field("shape", &self.shape)
            .field("names", &self.names)
            .finish()
    }
}

impl Model {
    /// Loads `path`. The input size is the model's own when it declares one; `size` (width,
    /// height) sets it for models exported with dynamic axes. Class names come from the
    /// ONNX metadata `names` that ultralytics' exporters write, else `class_names`, else
    /// `class0`, `class1`, ...
    pub fn load(
        path: impl AsRef<Path>,
        size: Option<[u32; 2]>,
        class_names: Option<&[String]>,
    ) -> Result<Self, ModelError> {
        Self::load_with(path, size, class_names, &Inference::default())
    }

    /// [`Model::load`] run by `inference`'s backend. tract reads and checks the model in
    /// either case (input, output layout, class names), so both backends accept the same
    /// files and decode the same way.
    pub fn load_with(
        path: impl AsRef<Path>,
        size: Option<[u32; 2]>,
        class_names: Option<&[String]>,
        inference: &Inference,
    ) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let load = |message: String| ModelError::Load {
            path: path.into(),
            message,
        };
        let mut model = tract_onnx::onnx()
            .model_for_path(path)
            .map_err(|e| load(format!("{e:#}")))?;
        let names_meta = model
            .properties
            .get("onnx.metadata_props.names")
            .and_then(|t| {
                t.try_as_plain_ram()
                    .ok()?
                    .to_scalar::<String>()
                    .ok()
                    .cloned()
            })
            .and_then(|s| parse_names(&s));
        let declared = model
            .input_fact(0)
            .map_err(|e| load(format!("{e:#}")))?
            .shape
            .as_concrete_finite()
            .ok()
            .flatten();
        let input_err = |found: String| ModelError::Input {
            path: path.into(),
            found,
        };
        let [w, h] = match (declared.as_deref(), size) {
            (Some([1, 3, h, w]), None) => [*w as u32, *h as u32],
            (Some(other), None) => return Err(input_err(format!("{other:?}"))),
            (_, Some(s)) => s,
            (None, None) => {
                return Err(input_err(
                    "with a dynamic shape (give the input size)".into(),
                ));
            }
        };
        model
            .set_input_fact(0, f32::fact([1, 3, h as usize, w as usize]).into())
            .map_err(|e| input_err(format!("{e:#}")))?;
        let typed = model.into_optimized().map_err(|e| load(format!("{e:#}")))?;
        let out_shape: Vec<usize> = typed
            .output_fact(0)
            .map_err(|e| load(format!("{e:#}")))?
            .shape
            .as_concrete()
            .map(|s| s.to_vec())
            .ok_or_else(|| load("the output shape is not fixed".into()))?;
        let known = names_meta
            .as_ref()
            .map(|n| n.len())
            .or(class_names.map(|n| n.len()));
        let shape =
            OutputShape::from_shape(&out_shape, known).map_err(|source| ModelError::Output {
                path: path.into(),
                source,
            })?;
        let names = names_meta
            .or_else(|| class_names.map(|n| n.to_vec()))
            .unwrap_or_else(|| (0..shape.classes).map(|c| format!("class{c}")).collect());
        let runner = match inference.backend {
            Backend::Tract => {
                Runner::Tract(typed.into_runnable().map_err(|e| load(format!("{e:#}")))?)
            }
            #[cfg(feature = "onnxruntime")]
            Backend::Onnxruntime => {
                drop(typed);
                let sessions = super::ort::Sessions::load(path, [w, h], inference)
                    .map_err(|e| load(e.to_string()))?;
                Runner::Ort(Arc::new(sessions))
            }
            #[cfg(not(feature = "onnxruntime"))]
            Backend::Onnxruntime => {
                return Err(ModelError::NoOnnxruntime { path: path.into() });
            }
        };
        Ok(Self {
            runner,
            input: [w, h],
            shape,
            names,
        })
    }

    /// What runs it.
    pub fn backend(&self) -> Backend {
        match self.runner {
            Runner::Tract(_) => Backend::Tract,
            #[cfg(feature = "onnxruntime")]
            Runner::Ort(_) => Backend::Onnxruntime,
        }
    }

    /// Input size (width, height).
    pub fn input_size(&self) -> [u32; 2] {
        self.input
    }

    /// What the output is.
    pub fn output_shape(&self) -> &OutputShape {
        &self.shape
    }

    /// Class names, by index.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Runs the model on a `[1, 3, H, W]` tensor (row-major) and returns the raw output.
    pub fn run(&self, input: &[f32], out: &mut Vec<f32>) -> Result<(), ModelError> {
        match &self.runner {
            Runner::Tract(plan) => run_tract(plan, self.input, input, out),
            #[cfg(feature = "onnxruntime")]
            Runner::Ort(sessions) => sessions
                .run(input, out)
                .map_err(|e| ModelError::Run(e.to_string())),
        }
    }
}

/// One tract inference of a `[1, 3, h, w]` tensor (`size` is `[w, h]`).
fn run_tract(
    plan: &Plan,
    size: [u32; 2],
    input: &[f32],
    out: &mut Vec<f32>,
) -> Result<(), ModelError> {
    let [w, h] = size.map(|v| v as usize);
    let tensor =
        Tensor::from_shape(&[1, 3, h, w], input).map_err(|e| ModelError::Run(format!("{e:#}")))?;
    let result = plan
        .run(tvec!(tensor.into()))
        .map_err(|e| ModelError::Run(format!("{e:#}")))?;
    let plain = result[0]
        .try_as_plain_ram()
        .map_err(|e| ModelError::Run(format!("{e:#}")))?;
    let view = plain
        .as_slice::<f32>()
        .map_err(|e| ModelError::Run(format!("{e:#}")))?;
    out.clear();
    out.extend_from_slice(view);
    Ok(())
}
