//! The onnxruntime backend (`onnxruntime` cargo feature): ONNX Runtime's shared library
//! loaded at run time (nothing linked at build time, so one binary runs where the library is
//! and says so where it is not), CPU by default, CUDA and TensorRT on request.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock, TryLockError};

use ort::environment::Environment;
use ort::ep;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;

use super::config::Inference;

/// What onnxruntime said when loading or running a model.
#[derive(Debug, thiserror::Error)]
pub enum OrtError {
    /// The library, a provider or the session would not load.
    #[error("onnxruntime: {0}")]
    Load(String),
    /// An inference failed.
    #[error("onnxruntime: {0}")]
    Run(String),
}

/// Sessions of one model. The mirrored view runs on a second thread while the first view
/// runs, and an onnxruntime session runs one inference at a time here (`&mut`): two
/// sessions, each run takes the first that is free.
pub struct Sessions {
    sessions: [Mutex<Session>; 2],
    input: [usize; 2],
}

/// The process's onnxruntime environment and the library it came from (a process loads one).
static ENV: OnceLock<Result<(PathBuf, Environment), String>> = OnceLock::new();

/// The library to load: the configured one, else `$ORT_DYLIB_PATH`, else the loader's
/// search path.
fn library(configured: &Path) -> PathBuf {
    if !configured.as_os_str().is_empty() {
        return configured.to_path_buf();
    }
    std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("libonnxruntime.so"))
}

fn environment(lib: &Path) -> Result<Environment, String> {
    let got = ENV.get_or_init(|| {
        let builder = ort::init_from(lib).map_err(|e| format!("{}: {e}", lib.display()))?;
        let env = builder
            .with_name("teabud")
            .build()
            .map_err(|e| format!("{}: {e}", lib.display()))?;
        Ok((lib.to_path_buf(), env))
    });
    match got {
        Ok((loaded, env)) if loaded == lib => Ok(env.clone()),
        Ok((loaded, _)) => Err(format!(
            "{} asked for, {} already loaded (one onnxruntime library per process)",
            lib.display(),
            loaded.display()
        )),
        Err(e) => Err(e.clone()),
    }
}

impl Sessions {
    /// Two sessions of `path` with input `[1, 3, h, w]` (`input` is `[w, h]`).
    pub fn load(path: &Path, input: [u32; 2], inference: &Inference) -> Result<Self, OrtError> {
        let env = environment(&library(&inference.library)).map_err(OrtError::Load)?;
        // `[detect]` validation names a bad provider early; a caller that skipped it (a
        // command-line flag) gets the same refusal here, never a run on the CPU instead.
        let providers = inference
            .providers
            .iter()
            .map(|p| match p.as_str() {
                "cpu" => Ok(ep::CPU::default().build()),
                "cuda" => Ok(ep::CUDA::default().build().error_on_failure()),
                "tensorrt" => Ok(ep::TensorRT::default()
                    .with_engine_cache(true)
                    .with_engine_cache_path(std::env::temp_dir().join("teabud-trt").display())
                    .build()
                    .error_on_failure()),
                other => Err(OrtError::Load(format!(
                    "execution provider {other:?} (one of {})",
                    super::config::PROVIDERS.join(", ")
                ))),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let session = || -> ort::Result<Session> {
            Session::builder(&env)?
                .with_optimization_level(GraphOptimizationLevel::All)?
                .with_intra_threads(inference.threads)?
                .with_inter_threads(1)?
                .with_execution_providers(&providers)?
                .commit_from_file(path)
        };
        let session = || session().map_err(|e| OrtError::Load(e.to_string()));
        Ok(Self {
            sessions: [Mutex::new(session()?), Mutex::new(session()?)],
            input: input.map(|v| v as usize),
        })
    }

    /// Runs one inference of a `[1, 3, H, W]` tensor into `out`.
    pub fn run(&self, input: &[f32], out: &mut Vec<f32>) -> Result<(), OrtError> {
        let run_err = |e: &dyn std::fmt::Display| OrtError::Run(e.to_string());
        let mut session = match self.sessions[0].try_lock() {
            Ok(s) => s,
            Err(TryLockError::WouldBlock) => self.sessions[1]
                .lock()
                .map_err(|_| run_err(&"a session panicked"))?,
            Err(TryLockError::Poisoned(_)) => return Err(run_err(&"a session panicked")),
        };
        let [w, h] = self.input;
        let tensor =
            TensorRef::from_array_view(([1usize, 3, h, w], input)).map_err(|e| run_err(&e))?;
        let outputs = session.run(ort::inputs![tensor]).map_err(|e| run_err(&e))?;
        let (_, data) = outputs[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| run_err(&e))?;
        out.clear();
        out.extend_from_slice(data);
        Ok(())
    }
}
