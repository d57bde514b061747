//! The service's configuration file (TOML). Every section has defaults, so an empty file is
//! a valid config; unknown keys are errors (a misspelt key must not be silently ignored).
//!
//! ```toml
//! [extract]            # cloud extraction, see teabud::cloud::extract
//! behind_m = 0.06
//! radius_m = 0.003
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::cloud::extract::ExtractParams;

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Cloud extraction (box -> bud cloud).
    pub extract: ExtractParams,
}

/// A config file that cannot be used, naming the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not valid TOML, or a key or value of the wrong kind (the message names it).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the parser says, with line and key.
        message: String,
    },
    /// A value out of its range.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field and the problem.
        message: String,
    },
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.into(),
            source,
        })?;
        Self::parse(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.into(),
                message,
            },
            ConfigError::Invalid { message, .. } => ConfigError::Invalid {
                path: path.into(),
                message,
            },
            other => other,
        })
    }

    /// Parses and validates config text (errors carry an empty path).
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: PathBuf::new(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.validate().map_err(|message| ConfigError::Invalid {
            path: PathBuf::new(),
            message,
        })?;
        Ok(config)
    }

    /// Checks every section.
    pub fn validate(&self) -> Result<(), String> {
        self.extract.validate().map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_is_default_and_values_override() {
        assert_eq!(Config::parse("").unwrap(), Config::default());
        let c = Config::parse("[extract]\nbehind_m = 0.08\nvoxel_cell = [0.002, 0.002, 0.002]\n")
            .unwrap();
        assert_eq!(c.extract.behind_m, 0.08);
        assert_eq!(c.extract.voxel_cell, [0.002; 3]);
        assert_eq!(c.extract.radius_m, ExtractParams::default().radius_m);
    }

    #[test]
    fn errors_name_the_field() {
        let e = Config::parse("[extract]\nbehnd_m = 0.08\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("behnd_m"), "{e}");
        let e = Config::parse("[extract]\nradius_m = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("extract.radius_m"), "{e}");
        let e = Config::parse("[extract]\nradius_min_points = \"six\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("radius_min_points"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("teabud.toml");
        std::fs::write(&path, "[extract]\nmax_depth_m = 0.05\n").unwrap();
        let e = Config::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("teabud.toml") && e.contains("extract.max_depth_m"),
            "{e}"
        );
        assert!(
            Config::load(dir.path().join("missing.toml"))
                .unwrap_err()
                .to_string()
                .contains("missing.toml")
        );
    }
}
