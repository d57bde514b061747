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

/// One declared parameter of a config section: its key, its doc, and how a command-line
/// value becomes its TOML value. Written by [`section!`](crate::section) from the field's
/// declaration, so the config file, the flags and the documented default all follow it.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    /// The key in its section (`max_points`).
    pub key: &'static str,
    /// The doc comment, one entry per line.
    pub doc: &'static [&'static str],
    /// The declared range, in words (`1..=64`, `> 0`), when it has one.
    pub range: fn() -> Option<String>,
    /// Reads a command-line value as this field's TOML value (see [`flag_value`]).
    pub parse: fn(&str) -> Result<toml::Value, String>,
}

/// A config section declared with [`section!`](crate::section).
pub trait Section: Default + serde::Serialize + serde::de::DeserializeOwned {
    /// The section's name in the file (`pose`).
    const NAME: &'static str;
    /// The section's doc comment, one entry per line.
    const DOC: &'static [&'static str];
    /// Its fields, in declaration order.
    const FIELDS: &'static [Field];
    /// Notes every field outside its declared range.
    fn check_ranges(&self, bad: &mut ParamErrors);
}

/// A declared range of values.
pub trait Range<T> {
    /// Whether `v` lies in the range (NaN never does).
    fn holds(&self, v: &T) -> bool;
    /// The range in words, for messages and docs.
    fn describe(&self) -> String;
}

impl<T: PartialOrd + fmt::Debug> Range<T> for std::ops::RangeInclusive<T> {
    fn holds(&self, v: &T) -> bool {
        self.contains(v)
    }
    fn describe(&self) -> String {
        format!("{:?}..={:?}", self.start(), self.end())
    }
}

/// A finite number above zero (each element, for an array).
#[derive(Debug, Clone, Copy)]
pub struct Positive;
/// A finite number of zero or more (each element, for an array).
#[derive(Debug, Clone, Copy)]
pub struct NonNegative;

macro_rules! sign_ranges {
    ($($t:ty),*) => {$(
        impl Range<$t> for Positive {
            fn holds(&self, v: &$t) -> bool {
                #[allow(clippy::unnecessary_cast)]
                let x = *v as f64;
                x.is_finite() && x > 0.0
            }
            fn describe(&self) -> String {
                "> 0".into()
            }
        }
        impl Range<$t> for NonNegative {
            fn holds(&self, v: &$t) -> bool {
                #[allow(clippy::unnecessary_cast)]
                let x = *v as f64;
                x.is_finite() && x >= 0.0
            }
            fn describe(&self) -> String {
                ">= 0".into()
            }
        }
        impl<const N: usize> Range<[$t; N]> for Positive {
            fn holds(&self, v: &[$t; N]) -> bool {
                v.iter().all(|x| Range::<$t>::holds(self, x))
            }
            fn describe(&self) -> String {
                "each > 0".into()
            }
        }
    )*};
}
sign_ranges!(f32, f64, usize, u32, u64);

/// Reads a command-line value as a TOML value of type `T`: the text as a TOML value
/// (`5`, `0.5`, `true`, `[1, 2]`, `"x"`), else as a bare string (`opvsm`, `models/a.onnx`),
/// else as a comma-separated list (`0,-1,0`); the first that `T` accepts.
pub fn flag_value<T: serde::Serialize + serde::de::DeserializeOwned>(
    text: &str,
) -> Result<toml::Value, String> {
    let as_toml = |t: &str| {
        toml::from_str::<toml::Table>(&format!("v = {t}"))
            .ok()
            .and_then(|mut table| table.remove("v"))
    };
    let list = || {
        let items: Option<Vec<toml::Value>> = text
            .split(',')
            .map(|t| as_toml(t.trim()).or_else(|| Some(toml::Value::String(t.trim().into()))))
            .collect();
        items.map(toml::Value::Array)
    };
    let candidates = [
        as_toml(text),
        Some(toml::Value::String(text.into())),
        list(),
    ];
    for value in candidates.into_iter().flatten() {
        if let Ok(v) = T::deserialize(value) {
            return toml::Value::try_from(v).map_err(|e| e.to_string());
        }
    }
    let name = std::any::type_name::<T>();
    Err(format!(
        "`{text}` is not a value of type {}",
        name.rsplit("::").next().unwrap_or(name)
    ))
}

/// A TOML value as the documented config writes it: single-precision numbers in their
/// shortest form (`0.004`, not the widened `0.004000000189989805`), and every float with a
/// decimal point.
pub fn render_value(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(x) => {
            let narrow = *x as f32;
            let text = if f64::from(narrow) == *x {
                narrow.to_string()
            } else {
                x.to_string()
            };
            if text.contains(['.', 'e', 'i', 'n']) {
                text
            } else {
                format!("{text}.0")
            }
        }
        toml::Value::Array(items) => {
            let inner: Vec<String> = items.iter().map(render_value).collect();
            format!("[{}]", inner.join(", "))
        }
        toml::Value::Table(t) => {
            let inner: Vec<String> = t
                .iter()
                .map(|(k, v)| format!("{k} = {}", render_value(v)))
                .collect();
            format!("{{ {} }}", inner.join(", "))
        }
        other => other.to_string(),
    }
}

/// Declares a config section once: each field's doc, type, default and (optionally) range.
/// From it follow the struct (serde, unknown keys rejected, every field defaulted), its
/// `Default`, the range checks, and the [`Section`] metadata that the default config file
/// and the command-line flags are generated from.
///
/// ```ignore
/// section! {
///     /// `[budget]`: per-stage time budgets.
///     pub struct BudgetConfig("budget"): Copy {
///         /// Detection of one frame, ms.
///         pub detect_ms: f64 = 60.0, in Positive;
///     }
/// }
/// ```
#[macro_export]
macro_rules! section {
    (
        $(#[doc = $sdoc:literal])*
        pub struct $name:ident ($key:literal) $(: $($extra:ident),+)? {
            $(
                $(#[doc = $fdoc:literal])*
                pub $field:ident : $ty:ty = $default:expr $(, in $range:expr)?;
            )*
        }
    ) => {
        $(#[doc = $sdoc])*
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize $(, $($extra),+)?)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $(
                $(#[doc = $fdoc])*
                pub $field: $ty,
            )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $($field: $default,)* }
            }
        }

        impl $crate::params::Section for $name {
            const NAME: &'static str = $key;
            const DOC: &'static [&'static str] = &[$($sdoc),*];
            const FIELDS: &'static [$crate::params::Field] = &[$(
                $crate::params::Field {
                    key: stringify!($field),
                    doc: &[$($fdoc),*],
                    range: || {
                        $(return Some($crate::params::Range::<$ty>::describe(&$range));)?
                        #[allow(unreachable_code)]
                        None
                    },
                    parse: $crate::params::flag_value::<$ty>,
                },
            )*];

            #[allow(unused_variables)]
            fn check_ranges(&self, bad: &mut $crate::params::ParamErrors) {
                $($(
                    let range = $range;
                    if !$crate::params::Range::<$ty>::holds(&range, &self.$field) {
                        bad.push(
                            $key,
                            stringify!($field),
                            format!(
                                "{:?} (must be {})",
                                self.$field,
                                $crate::params::Range::<$ty>::describe(&range)
                            ),
                        );
                    }
                )?)*
            }
        }
    };
}

/// A finite number above zero and at most the bound.
#[derive(Debug, Clone, Copy)]
pub struct PositiveAtMost(pub f64);

impl Range<f64> for PositiveAtMost {
    fn holds(&self, v: &f64) -> bool {
        v.is_finite() && *v > 0.0 && *v <= self.0
    }
    fn describe(&self) -> String {
        format!("> 0 and <= {}", self.0)
    }
}
