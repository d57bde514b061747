//! Bad parameters, as every validator reports them: each bad field named as in the config
//! file (`section.field`), with what is wrong, all of them at once.

use std::fmt;

/// One bad parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{section}.{field}: {problem}")]
pub struct ParamError {
    /// The config section (`extract`, `pose`, ..).
    pub section: &'static str,
    /// The field, as in the config file.
    pub field: &'static str,
    /// What is wrong, with the value.
    pub problem: String,
}

/// Every bad parameter of a set (never empty when returned as an error).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ParamErrors(pub Vec<ParamError>);

impl ParamErrors {
    /// Notes a bad `field` of `section`.
    pub fn push(&mut self, section: &'static str, field: &'static str, problem: String) {
        self.0.push(ParamError {
            section,
            field,
            problem,
        });
    }

    /// `Ok` when nothing was noted.
    pub fn into_result(self) -> Result<(), ParamErrors> {
        if self.0.is_empty() { Ok(()) } else { Err(self) }
    }

    /// The bad fields, in the order found.
    pub fn fields(&self) -> Vec<&'static str> {
        self.0.iter().map(|e| e.field).collect()
    }
}

impl fmt::Display for ParamErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str("; ")?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ParamErrors {}
