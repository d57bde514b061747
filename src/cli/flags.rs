//! The config's fields as command-line flags, generated from their declarations
//! ([`teabud::config::sections`]): `--SECTION-FIELD VALUE` on the service's commands, and the
//! `[pose]` fields by their own names on `teabud pose` and `eval-pose`. A flag's value is read
//! as the field's type reads it in the file (`5`, `0.5`, `true`, `opvsm`, `0,-1,0`).

use clap::{Arg, ArgMatches, Args, Command, FromArgMatches};
use teabud::config::{Config, Override, sections};
use teabud::params::render_value;

/// Which fields become flags, and how they are named.
#[derive(Debug, Clone, Copy)]
struct Rendering {
    /// `--pose-picking-mm` (true) or `--picking-mm` (false).
    prefixed: bool,
    /// Only this section's fields.
    only: Option<&'static str>,
    /// Fields the command declares itself.
    skip: &'static [&'static str],
}

const SERVICE: Rendering = Rendering {
    prefixed: true,
    only: None,
    skip: &[],
};

const POSE: Rendering = Rendering {
    prefixed: false,
    only: Some("pose"),
    skip: &["method", "up"],
};

/// Short names of the service's most used flags.
const ALIASES: &[(&str, &str)] = &[("detect-model", "model"), ("pipeline-workers", "workers")];

/// The flag of `section.key`, without its dashes.
pub fn flag_name(section: &str, key: &str, prefixed: bool) -> String {
    let key = key.replace('_', "-");
    if prefixed {
        format!("{section}-{key}")
    } else {
        key
    }
}

/// Each flag of a rendering: its name, section and field.
fn each(r: Rendering) -> impl Iterator<Item = (String, &'static str, teabud::params::Field)> {
    sections()
        .into_iter()
        .filter(move |s| r.only.is_none_or(|o| o == s.name))
        .flat_map(move |s| {
            s.fields
                .iter()
                .filter(move |f| !r.skip.contains(&f.key))
                .map(move |f| (flag_name(s.name, f.key, r.prefixed), s.name, *f))
        })
}

fn augment(cmd: Command, r: Rendering) -> Command {
    let defaults = toml::Value::try_from(Config::default()).expect("the default serialises");
    let mut cmd = cmd;
    for (name, section, field) in each(r) {
        let default = defaults
            .get(section)
            .and_then(|t| t.get(field.key))
            .map_or_else(|| "unset".to_string(), render_value);
        let doc = field
            .doc
            .iter()
            .map(|l| l.trim())
            .collect::<Vec<_>>()
            .join(" ");
        // The first sentence for -h; the whole doc, the range and the default for --help.
        let short = doc.split(". ").next().unwrap_or(&doc).trim_end_matches('.');
        let range = (field.range)().map_or(String::new(), |r| format!("; range {r}"));
        let parse = field.parse;
        let aliases: Vec<&str> = ALIASES
            .iter()
            .filter(|(long, _)| r.prefixed && *long == name)
            .map(|(_, short)| *short)
            .collect();
        cmd = cmd.arg(
            Arg::new(name.clone())
                .long(name)
                .visible_aliases(aliases)
                .value_name("VALUE")
                .help(format!("{short} [{section}.{}: {default}]", field.key))
                .long_help(format!(
                    "{doc}\n[{section}] {} = {default}{range}",
                    field.key
                ))
                .help_heading(if r.prefixed {
                    format!("Config [{section}]")
                } else {
                    "Pose parameters ([pose] of the config)".to_string()
                })
                .value_parser(move |v: &str| parse(v)),
        );
    }
    cmd
}

fn collect(m: &ArgMatches, r: Rendering) -> Vec<Override> {
    each(r)
        .filter_map(|(name, section, field)| {
            m.get_one::<toml::Value>(&name).map(|v| Override {
                section,
                key: field.key,
                value: v.clone(),
            })
        })
        .collect()
}

macro_rules! flag_set {
    ($(#[doc = $doc:literal])* $name:ident, $rendering:expr) => {
        $(#[doc = $doc])*
        #[derive(Debug, Clone, Default)]
        pub struct $name(pub Vec<Override>);

        impl Args for $name {
            fn augment_args(cmd: Command) -> Command {
                augment(cmd, $rendering)
            }
            fn augment_args_for_update(cmd: Command) -> Command {
                augment(cmd, $rendering)
            }
        }

        impl FromArgMatches for $name {
            fn from_arg_matches(m: &ArgMatches) -> Result<Self, clap::Error> {
                Ok(Self(collect(m, $rendering)))
            }
            fn update_from_arg_matches(&mut self, m: &ArgMatches) -> Result<(), clap::Error> {
                self.0 = collect(m, $rendering);
                Ok(())
            }
        }
    };
}

flag_set!(
    /// `--SECTION-FIELD VALUE` for every field of every section.
    ConfigFlags,
    SERVICE
);

flag_set!(
    /// The `[pose]` fields by their own names (`--k 5`), but `method` and `up`, which
    /// `teabud pose` and `eval-pose` declare themselves.
    PoseFlags,
    POSE
);

#[cfg(test)]
mod tests {
    use super::*;

    /// Every declared field has its flag, whose help carries the default the file has.
    #[test]
    fn every_field_has_a_flag_with_its_default() {
        let cmd = ConfigFlags::augment_args(Command::new("t"));
        let toml = teabud::config::default_toml();
        for s in sections() {
            for f in s.fields {
                let name = flag_name(s.name, f.key, true);
                let arg = cmd
                    .get_arguments()
                    .find(|a| a.get_long() == Some(name.as_str()))
                    .unwrap_or_else(|| panic!("no --{name}"));
                let help = arg.get_help().unwrap().to_string();
                let default = help.rsplit(": ").next().unwrap().strip_suffix(']').unwrap();
                assert!(
                    toml.contains(&format!("\n{} = {default}\n", f.key)) || default == "unset",
                    "--{name}: {help}"
                );
            }
        }
    }
}
