//! The scenario config: one TOML file (plus `--set KEY=VALUE` overrides) that fixes the robot, the
//! plant options, the rates, both controllers and the scenario of a run.
//!
//! Loading is three steps, each of which names the offending key when it refuses:
//! 1. parse the file into a TOML table and apply the overrides to it (the override's value is TOML);
//! 2. deserialize it with unknown keys rejected (`deny_unknown_fields`), wrong types reported with
//!    the dotted path of the key (`serde_path_to_error`);
//! 3. check every value's range ([`Config::validate`]).
//!
//! Every table may be left out: its defaults are the paper's two-axle scout.

mod convert;
mod tables;
mod validate;

pub use tables::*;

use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// The largest train the runtime supports (the wire messages of the multi-process runtime are
/// sized for it).
pub const MAX_AXLES: usize = 16;

/// Why a config was refused. Every message names the key (or file) and, for a value, the allowed range.
#[derive(Debug, Error)]
pub enum ConfigLoadError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The path as given.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The path is not a regular file (a FIFO, a device, a directory).
    #[error("{path} is not a regular file: a config is a TOML file")]
    NotRegular {
        /// The path as given.
        path: String,
    },
    /// The file is too large to be a config.
    #[error("{path} is {bytes} bytes, larger than 1 MiB: not a config file")]
    TooLarge {
        /// The path as given.
        path: String,
        /// Its size.
        bytes: u64,
    },
    /// The file holds no table and no key.
    #[error("{path} is empty (no table, no key): say at least which scenario to run")]
    Empty {
        /// The path as given.
        path: String,
    },
    /// The file is not valid TOML.
    #[error("{path} is not valid TOML: {message}")]
    Syntax {
        /// The path as given.
        path: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A `--set` argument is not `KEY=VALUE` with a TOML value, or sets into a non-table.
    #[error("--set {arg}: {message}")]
    Override {
        /// The argument as given.
        arg: String,
        /// What is wrong with it.
        message: String,
    },
    /// A key is unknown or a value has the wrong type.
    #[error("{key}: {message}")]
    Schema {
        /// The dotted key.
        key: String,
        /// The deserializer's message.
        message: String,
    },
    /// A value is out of range.
    #[error("{key} = {value} {allowed}")]
    Invalid {
        /// The dotted key.
        key: String,
        /// The value as written.
        value: String,
        /// The allowed range, as a phrase.
        allowed: String,
    },
}

fn invalid(
    key: &str,
    value: impl std::fmt::Display,
    allowed: impl Into<String>,
) -> ConfigLoadError {
    ConfigLoadError::Invalid {
        key: key.to_owned(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

/// A whole scenario config.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// `[robot]`.
    pub robot: RobotConfig,
    /// `[model]`.
    pub model: ModelConfig,
    /// `[sensors]`.
    pub sensors: SensorsConfig,
    /// `[frame]`.
    pub frame: FrameConfig,
    /// `[disturbance]`.
    pub disturbance: DisturbanceConfig,
    /// `[slip]`.
    pub slip: SlipConfig,
    /// `[plant]`.
    pub plant: PlantConfig,
    /// `[rates]`.
    pub rates: RatesConfig,
    /// `[kinematic]`.
    pub kinematic: KinematicConfig,
    /// `[axle_controller]`.
    pub axle_controller: AxleControllerConfig,
    /// `[scenario]`.
    pub scenario: ScenarioConfig,
    /// `[scan]`.
    pub scan: ScanConfig,
    /// `[campaign]`.
    pub campaign: CampaignConfig,
    /// `[realtime]`.
    pub realtime: RealtimeConfig,
    /// `[record]`.
    pub record: RecordConfig,
    /// `[live]`.
    pub live: LiveConfig,
}

impl Config {
    /// Loads `path`, applies `overrides` (each `KEY=VALUE`, VALUE in TOML syntax) and validates.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigLoadError> {
        let shown = path.display().to_string();
        let text = read_config_file(path, &shown)?;
        // Every table may be left out, but a file that says nothing at all is taken for a
        // mistake (a truncated copy, the wrong path), not for "all defaults".
        if text.parse::<toml::Table>().is_ok_and(|t| t.is_empty()) {
            return Err(ConfigLoadError::Empty { path: shown });
        }
        Self::from_toml_str(&text, &shown, overrides)
    }

    /// Parses `text` (named `origin` in messages), applies `overrides` and validates.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        overrides: &[String],
    ) -> Result<Self, ConfigLoadError> {
        let mut table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigLoadError::Syntax {
                    path: origin.to_owned(),
                    message: one_line(&e.to_string()),
                })?;
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let config: Config =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
                let path = e.path().to_string();
                let message = one_line(&e.inner().to_string());
                ConfigLoadError::Schema {
                    key: if path == "." {
                        "config".to_owned()
                    } else {
                        path
                    },
                    message,
                }
            })?;
        config.validate()?;
        Ok(config)
    }

    /// The config as TOML text (what a recording's `config` metadata and a node's config file
    /// hold); every value is written, so the text loads back to the same config.
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }
}

/// The largest config file read (a scenario is a few KiB).
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The text of a config file: a regular file of at most [`MAX_CONFIG_BYTES`] (a FIFO would block
/// for ever, a device such as `/dev/zero` never end), read without trusting its size.
fn read_config_file(path: &Path, shown: &str) -> Result<String, ConfigLoadError> {
    use std::io::Read;
    let read_error = |source| ConfigLoadError::Read {
        path: shown.to_owned(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(read_error)?;
    if !meta.is_file() {
        return Err(ConfigLoadError::NotRegular {
            path: shown.to_owned(),
        });
    }
    let too_large = |bytes| ConfigLoadError::TooLarge {
        path: shown.to_owned(),
        bytes,
    };
    if meta.len() > MAX_CONFIG_BYTES {
        return Err(too_large(meta.len()));
    }
    let mut text = String::new();
    std::fs::File::open(path)
        .map_err(read_error)?
        .take(MAX_CONFIG_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(read_error)?;
    if text.len() as u64 > MAX_CONFIG_BYTES {
        return Err(too_large(text.len() as u64));
    }
    Ok(text)
}

/// Applies one `KEY=VALUE` override to the table.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigLoadError> {
    let fail = |message: String| ConfigLoadError::Override {
        arg: arg.to_owned(),
        message,
    };
    let (key, value) = arg
        .split_once('=')
        .ok_or_else(|| fail("expected KEY=VALUE".into()))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if key.is_empty() || parts.iter().any(|p| p.is_empty()) {
        return Err(fail(
            "the key must be dotted names like scenario.case".into(),
        ));
    }
    // The value is TOML: parse it as the right-hand side of an assignment.
    let doc: toml::Table =
        format!("v = {}", value.trim())
            .parse()
            .map_err(|e: toml::de::Error| {
                fail(format!("the value is not TOML: {}", one_line(e.message())))
            })?;
    let value = doc
        .get("v")
        .cloned()
        .ok_or_else(|| fail("the value is empty".into()))?;
    let (last, tables) = parts.split_last().ok_or_else(|| fail("empty key".into()))?;
    let mut cur = table;
    for (i, part) in tables.iter().enumerate() {
        let entry = cur
            .entry((*part).to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry
            .as_table_mut()
            .ok_or_else(|| fail(format!("{} is not a table", parts[..=i].join("."))))?;
    }
    cur.insert((*last).to_owned(), value);
    Ok(())
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str, sets: &[&str]) -> Result<Config, ConfigLoadError> {
        let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
        Config::from_toml_str(text, "test.toml", &sets)
    }

    fn refused(text: &str, sets: &[&str]) -> String {
        match load(text, sets) {
            Ok(c) => panic!("accepted: {c:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn empty_config_is_the_scout() {
        assert_eq!(load("", &[]).unwrap(), Config::default());
    }

    #[test]
    fn overrides_take_toml_values() {
        let c = load(
            "",
            &[
                "scenario.case=2",
                "scenario.start=[-1.0, 1.0, 0.0]",
                "kinematic.supervisor=false",
            ],
        )
        .unwrap();
        assert_eq!(c.scenario.case, 2);
        assert_eq!(c.scenario.start, [-1.0, 1.0, 0.0]);
        assert!(!c.kinematic.supervisor);
    }

    #[test]
    fn refusals_name_the_key_value_and_range() {
        let cases: &[(&str, &[&str], &str)] = &[
            (
                "[kinematic]\nradius_m = 0.2\n",
                &[],
                "kinematic.radius_m = 0.2 is below 1/kappa_max_per_m = 0.333333",
            ),
            (
                "[robot]\nmass_kg = -1.0\n",
                &[],
                "robot.mass_kg = -1 must be finite and > 0",
            ),
            (
                "[robot]\nn_axles = 1\n",
                &[],
                "robot.n_axles = 1 must be in [2, 16]",
            ),
            (
                "[robot]\nmass = 1.0\n",
                &[],
                "robot.mass: unknown field `mass`, expected one of `n_axles`, `mass_kg`",
            ),
            (
                "[robot]\nmass_kg = \"heavy\"\n",
                &[],
                "robot.mass_kg: invalid type: string \"heavy\"",
            ),
            (
                "[scenario]\ncase = 4\n",
                &[],
                "scenario.case = 4 must be 1, 2 or 3",
            ),
            (
                "[rates]\naxle_hz = 300\n",
                &[],
                "rates.axle_hz = 300 must divide rates.plant_hz = 1000",
            ),
            (
                "",
                &["scenario.duration_s=-1.0"],
                "scenario.duration_s = -1 must be in (0, 86400]",
            ),
            ("", &["scenario.start=[0.0, 0.0]"], "scenario.start"),
            ("", &["nonsense=1"], "unknown field `nonsense`"),
            (
                "",
                &["scenario.case"],
                "--set scenario.case: expected KEY=VALUE",
            ),
            (
                "",
                &["axle_controller.k2=30.0"],
                "axle_controller.k2 = 30 is too large for the axle rate",
            ),
            (
                "[plant]\nsubsteps = 0\n",
                &[],
                "plant.substeps = 0 must be >= 1",
            ),
            ("[scenario\n", &[], "test.toml is not valid TOML"),
        ];
        for (text, sets, expected) in cases {
            let msg = refused(text, sets);
            assert!(msg.contains(expected), "{text:?} {sets:?}: {msg}");
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
}
