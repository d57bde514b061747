//! JSON Lines to stdout or a file.

use std::io::Write;
use std::path::Path;

use super::{FrameOutput, Sink, SinkError};

/// JSON Lines: one record per line, to stdout or a file (flushed each frame, so a reader
/// tailing it, or a crash, loses nothing already written).
pub struct JsonLines {
    out: Box<dyn Write + Send>,
    target: String,
}

impl JsonLines {
    /// To standard output.
    pub fn stdout() -> Self {
        Self {
            out: Box::new(std::io::stdout()),
            target: "stdout".into(),
        }
    }

    /// To a new file (truncated if it exists).
    pub fn create(path: &Path) -> Result<Self, SinkError> {
        let file = std::fs::File::create(path).map_err(|source| SinkError::Io {
            target: path.display().to_string(),
            source,
        })?;
        Ok(Self {
            out: Box::new(std::io::BufWriter::new(file)),
            target: path.display().to_string(),
        })
    }
}

impl Sink for JsonLines {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        let io = |source| SinkError::Io {
            target: self.target.clone(),
            source,
        };
        serde_json::to_writer(&mut self.out, &frame.record).map_err(|e| io(e.into()))?;
        self.out.write_all(b"\n").map_err(io)?;
        self.out.flush().map_err(io)
    }

    fn flush(&mut self) -> Result<(), SinkError> {
        self.out.flush().map_err(|source| SinkError::Io {
            target: self.target.clone(),
            source,
        })
    }
}
