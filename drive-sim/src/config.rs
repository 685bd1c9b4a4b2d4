//! The simulated world's configuration: one TOML file with the robot's
//! numbers (mirroring the robot crate's defaults), the sizes of the seeded
//! errors, the plant's integration and lockstep settings, and the drives'
//! defaults. The default file is `drive-sim/config/default.toml`, built into
//! the binary (`--config` replaces it as a whole: every field is required).
//!
//! Guarantees: unknown fields, missing fields, wrong types and out-of-range
//! values are refused with an error that names the file, the field (its
//! dotted path) and what was expected. Does not do: merge partial files.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The built-in default configuration (the text of `config/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The nominal robot (the gateway's model); the plant perturbs it.
    pub robot: robot::RobotParams,
    /// Sizes of the seeded perturbation nominal → true (anchors, friction, inertia).
    pub perturbation: robot::Perturbation,
    /// Sensor errors and the mechanical calibration data's error.
    pub sensors: SensorConfig,
    /// Plant integration and lockstep.
    pub plant: PlantConfig,
    /// Drive defaults (object dictionary defaults and loop gains).
    pub drive: DriveConfig,
}

/// Sensor mounting and measurement errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Standard deviation of each homing mark's mounting error along its leg, m.
    pub mark_mounting_sigma_m: f64,
    /// Standard deviation of the error of the mechanical calibration data, m.
    pub calibration_sigma_m: f64,
}

/// The plant process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// RK4 sub-step, µs; a cycle of period T takes ceil(T / substep) equal steps.
    pub substep_us: u32,
    /// A drive that has not reported a SYNC this long after the first report
    /// of that SYNC is declared stalled (unpowered), ms.
    pub stall_timeout_ms: u64,
    /// Before the first step the plant waits this long for all four drives, ms.
    pub startup_timeout_ms: u64,
    /// A random initial pose is drawn uniformly from the workspace shrunk by
    /// this factor about its centre, 1 (0 < f ≤ 1).
    pub initial_pose_fraction: f64,
}

/// Defaults of every drive's object dictionary and its control loops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveConfig {
    /// Default of 0x1006 communication cycle period, µs (the SYNC period the
    /// plant integrates when the master does not set it).
    pub cycle_period_us: u32,
    /// 0x1008 manufacturer device name.
    pub device_name: String,
    /// 0x1009 manufacturer hardware version.
    pub hardware_version: String,
    /// 0x100A manufacturer software version.
    pub software_version: String,
    /// 0x1018 sub 1 vendor-ID.
    pub vendor_id: u32,
    /// 0x1018 sub 2 product code.
    pub product_code: u32,
    /// 0x1018 sub 3 revision number.
    pub revision: u32,
    /// 0x1018 sub 4 serial number of node 1; node n has this + n − 1.
    pub serial_base: u32,
    /// 0x2001 velocity loop proportional gain, N·m per rad/s at the motor.
    pub velocity_kp_nm_s_per_rad: f32,
    /// 0x2002 velocity loop integral gain, N·m per rad at the motor.
    pub velocity_ki_nm_per_rad: f32,
    /// 0x2003 position loop gain (velocity command per position error), 1/s.
    pub position_kp_per_s: f32,
    /// 0x6065 following error window, counts.
    pub following_error_window_counts: u32,
    /// 0x6066 following error time out, ms.
    pub following_error_timeout_ms: u16,
    /// 0x6099 sub 1 homing speed while searching the switch, counts/s.
    pub homing_switch_speed_counts_per_s: u32,
    /// 0x6099 sub 2 homing speed while searching the index pulse, counts/s.
    pub homing_zero_speed_counts_per_s: u32,
    /// 0x609A homing acceleration, counts/s².
    pub homing_acceleration_counts_per_s2: u32,
    /// Link timeout: a drive that waits longer than this for the plant's
    /// answer considers the plant lost (faults, goes on without it), ms.
    pub plant_timeout_ms: u64,
}

/// A configuration that could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not TOML.
    #[error("{file}: not valid TOML: {message}")]
    Syntax {
        /// The file.
        file: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A field is unknown, missing or of the wrong type.
    #[error("{file}: field `{field}`: {message}")]
    Field {
        /// The file.
        file: PathBuf,
        /// Dotted path of the field.
        field: String,
        /// What was wrong and what was expected.
        message: String,
    },
    /// A value is out of range.
    #[error("{file}: field `{field}`: {message}")]
    Value {
        /// The file.
        file: PathBuf,
        /// Dotted path of the field.
        field: String,
        /// What was expected.
        message: String,
    },
}

impl ConfigError {
    /// The dotted path of the offending field, if the error has one.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Field { field, .. } | ConfigError::Value { field, .. } => Some(field),
            _ => None,
        }
    }
}

impl Config {
    /// The built-in default configuration.
    pub fn default_config() -> Config {
        // The built-in file is checked by a unit test; falling back to the
        // robot crate's defaults keeps this infallible.
        Config::parse(DEFAULT_TOML, Path::new("<built-in default.toml>"))
            .unwrap_or_else(|_| Config::fallback())
    }

    /// Load `path`, or the built-in default when `None`.
    pub fn load(path: Option<&Path>) -> Result<Config, ConfigError> {
        match path {
            None => Ok(Config::default_config()),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|source| ConfigError::Read {
                    file: p.to_owned(),
                    source,
                })?;
                Config::parse(&text, p)
            }
        }
    }

    /// Parse and validate TOML text; `file` is used in error messages.
    pub fn parse(text: &str, file: &Path) -> Result<Config, ConfigError> {
        let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::Syntax {
            file: file.to_owned(),
            message: one_line(&e.to_string()),
        })?;
        let cfg: Config = serde_path_to_error::deserialize(de).map_err(|e| {
            let mut field = e.path().to_string();
            let message = one_line(&e.inner().to_string());
            // serde names an unknown field in the message, at its parent's path
            let named = ["unknown field", "missing field"]
                .iter()
                .find_map(|k| message.find(k).map(|at| &message[at..]));
            if let Some(name) = named.and_then(backticked) {
                // an empty key (`"" = 1`) is spelt as TOML quotes it
                let name = if name.is_empty() { "\"\"" } else { name };
                if !(field == name || field.ends_with(&format!(".{name}"))) {
                    field = if field == "." || field.is_empty() {
                        name.to_owned()
                    } else {
                        format!("{field}.{name}")
                    };
                }
            }
            if field.is_empty() || field == "." {
                field = "<top level>".to_owned();
            }
            ConfigError::Field {
                file: file.to_owned(),
                field,
                message,
            }
        })?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        let bad = |field: &str, message: &str| ConfigError::Value {
            file: file.to_owned(),
            field: field.to_owned(),
            message: message.to_owned(),
        };
        self.robot.validate().map_err(|e| {
            let s = e.to_string();
            let (field, msg) = s.split_once(": ").unwrap_or(("robot", &s));
            bad(&format!("robot.{field}"), msg)
        })?;
        let non_neg = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, "expected a finite number ≥ 0"))
            }
        };
        non_neg(
            "perturbation.anchor_sigma_m",
            self.perturbation.anchor_sigma_m,
        )?;
        non_neg(
            "perturbation.friction_rel_sigma",
            self.perturbation.friction_rel_sigma,
        )?;
        non_neg(
            "perturbation.inertia_rel_sigma",
            self.perturbation.inertia_rel_sigma,
        )?;
        non_neg(
            "sensors.mark_mounting_sigma_m",
            self.sensors.mark_mounting_sigma_m,
        )?;
        non_neg(
            "sensors.calibration_sigma_m",
            self.sensors.calibration_sigma_m,
        )?;
        if self.plant.substep_us == 0 {
            return Err(bad("plant.substep_us", "expected at least 1 µs"));
        }
        let f = self.plant.initial_pose_fraction;
        if !(f > 0.0 && f <= 1.0) {
            return Err(bad("plant.initial_pose_fraction", "expected 0 < f ≤ 1"));
        }
        if self.drive.cycle_period_us == 0 {
            return Err(bad("drive.cycle_period_us", "expected at least 1 µs"));
        }
        for (field, v) in [
            (
                "drive.velocity_kp_nm_s_per_rad",
                self.drive.velocity_kp_nm_s_per_rad,
            ),
            (
                "drive.velocity_ki_nm_per_rad",
                self.drive.velocity_ki_nm_per_rad,
            ),
            ("drive.position_kp_per_s", self.drive.position_kp_per_s),
        ] {
            non_neg(field, f64::from(v))?;
        }
        if self.drive.device_name.len() <= 4 {
            return Err(bad(
                "drive.device_name",
                "expected more than 4 bytes (read by segmented SDO)",
            ));
        }
        Ok(())
    }

    /// The robot crate's defaults with this crate's other defaults; used only
    /// if the built-in file were broken (a unit test proves it is not).
    fn fallback() -> Config {
        Config {
            robot: robot::RobotParams::default(),
            perturbation: robot::Perturbation::default(),
            sensors: SensorConfig {
                mark_mounting_sigma_m: 0.0005,
                calibration_sigma_m: 2e-6,
            },
            plant: PlantConfig {
                substep_us: 250,
                stall_timeout_ms: 2000,
                startup_timeout_ms: 20_000,
                initial_pose_fraction: 0.9,
            },
            drive: DriveConfig {
                cycle_period_us: 2000,
                device_name: "Moving Slide simulated CiA 402 servo drive".to_owned(),
                hardware_version: "sim-1".to_owned(),
                software_version: env!("CARGO_PKG_VERSION").to_owned(),
                vendor_id: 0x0000_0000,
                product_code: 0x0000_0402,
                revision: 0x0001_0000,
                serial_base: 1,
                velocity_kp_nm_s_per_rad: 0.03,
                velocity_ki_nm_per_rad: 2.0,
                position_kp_per_s: 20.0,
                following_error_window_counts: 16384,
                following_error_timeout_ms: 20,
                homing_switch_speed_counts_per_s: 4096,
                homing_zero_speed_counts_per_s: 1024,
                homing_acceleration_counts_per_s2: 65536,
                plant_timeout_ms: 3000,
            },
        }
    }
}

fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

fn backticked(s: &str) -> Option<&str> {
    let start = s.find('`')? + 1;
    let end = s[start..].find('`')? + start;
    Some(&s[start..end])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("test.toml"))
    }

    #[test]
    fn an_empty_key_is_named() {
        // found by the config fuzz target (fuzz/artifacts/config/crash-2339…)
        for text in ["\n\"\"=2", "[robot]\n\"\" = 1"] {
            let e = parse(text).unwrap_err();
            let field = e.field().unwrap().to_owned();
            assert!(!field.is_empty(), "{e}");
            assert!(e.to_string().contains(&format!("`{field}`")), "{e}");
        }
    }

    #[test]
    fn default_file_loads_and_mirrors_the_robot_crate() {
        let c = parse(DEFAULT_TOML).unwrap();
        assert_eq!(c.robot, robot::RobotParams::default());
        assert_eq!(c.perturbation, robot::Perturbation::default());
        assert_eq!(c, Config::fallback());
    }

    #[test]
    fn syntax_error_names_the_file() {
        let e = parse("robot = [").unwrap_err();
        assert!(matches!(e, ConfigError::Syntax { .. }));
        assert!(e.to_string().starts_with("test.toml:"), "{e}");
    }

    #[test]
    fn unknown_field_is_named() {
        let text = DEFAULT_TOML.replace("[plant]", "[plant]\nwarp_factor = 9");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field(), Some("plant.warp_factor"), "{e}");
        assert!(e.to_string().contains("unknown field"), "{e}");
    }

    #[test]
    fn missing_field_is_named() {
        let text: String = DEFAULT_TOML
            .lines()
            .filter(|l| !l.starts_with("substep_us"))
            .collect::<Vec<_>>()
            .join("\n");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field(), Some("plant.substep_us"), "{e}");
        assert!(e.to_string().contains("missing field"), "{e}");
    }

    #[test]
    fn wrong_type_is_named_with_what_was_expected() {
        let text = DEFAULT_TOML.replace("substep_us = 250", "substep_us = \"fast\"");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field(), Some("plant.substep_us"), "{e}");
        assert!(e.to_string().contains("expected"), "{e}");
    }

    #[test]
    fn out_of_range_value_is_named() {
        let text =
            DEFAULT_TOML.replace("initial_pose_fraction = 0.9", "initial_pose_fraction = 1.5");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field(), Some("plant.initial_pose_fraction"), "{e}");
        let text = DEFAULT_TOML.replace("screw_lead_m = 0.01", "screw_lead_m = -0.01");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field(), Some("robot.geometry.screw_lead_m"), "{e}");
    }

    #[test]
    fn unreadable_file_is_named() {
        let e = Config::load(Some(Path::new("/nonexistent/drive-sim.toml"))).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/drive-sim.toml: cannot read"),
            "{e}"
        );
    }
}
