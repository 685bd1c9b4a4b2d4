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
    /// The effects of a real robot the gateway's model does not contain.
    pub world: WorldConfig,
}

/// The realistic world (`crate::physics`, docs/ARCHITECTURE.md "The simulated
/// world"): each effect of a real Moving Slide that the gateway's rigid model
/// leaves out, with the size it has by default. `ideal = true` (or
/// `drive-sim up --ideal`) turns every one of them off and gives the rigid
/// world of the `robot` crate's plant with exact sensors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    /// Rigid plant, exact sensors, calibration data to
    /// `sensors.ideal_calibration_sigma_m`.
    pub ideal: bool,
    /// RK4 sub-step of the realistic plant, µs (its stiff transmission needs
    /// a shorter one than `plant.substep_us`).
    pub substep_us: u32,
    /// The legs' moving parts.
    pub legs: LegMassConfig,
    /// The drives' current loops and motors.
    pub current_loop: CurrentLoopConfig,
    /// Screw and coupling between motor and leg.
    pub transmission: TransmissionConfig,
    /// Friction beyond the model's smooth law.
    pub friction: FrictionConfig,
    /// How a drive measures velocity.
    pub encoder: EncoderConfig,
    /// Homing marks, index pulses, touch probes.
    pub marks: MarksConfig,
    /// When each drive applies its RPDO and samples its TPDO.
    pub timing: TimingConfig,
}

/// The nut and tube of each leg, a point mass riding with the leg.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LegMassConfig {
    /// Nominal moving mass per leg, kg.
    pub moving_mass_kg: f64,
    /// Relative standard deviation per leg, 1.
    pub moving_mass_rel_sigma: f64,
    /// Distance of its centre behind the platform anchor along the leg, m.
    pub moving_mass_offset_m: f64,
}

/// The drive's current loop and the motor's torque.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurrentLoopConfig {
    /// Nominal time constant of the first-order torque lag, µs.
    pub time_constant_us: f64,
    /// Half-width of the uniform per-drive spread of it, relative, 1.
    pub time_constant_rel_spread: f64,
    /// Standard deviation of the torque-constant error per drive, relative, 1.
    pub torque_constant_rel_sigma: f64,
    /// Commutation ripple amplitude, share of the motor's torque, 1.
    pub ripple_rel_torque: f64,
    /// Ripple periods per motor revolution.
    pub ripple_per_rev: f64,
    /// Cogging amplitude, share of the rated torque, 1.
    pub cogging_rel_rated: f64,
    /// Cogging periods per motor revolution.
    pub cogging_per_rev: f64,
}

/// Compliance and lost motion between motor and leg.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransmissionConfig {
    /// Nominal axial stiffness of screw, nut, bearings and coupling, N/µm.
    pub stiffness_n_per_um: f64,
    /// Relative standard deviation per leg, 1.
    pub stiffness_rel_sigma: f64,
    /// Damping ratio of the motor against the transmission, 1.
    pub damping_ratio: f64,
    /// Nominal backlash (total lost motion), µm.
    pub backlash_um: f64,
    /// Half-width of the uniform per-leg spread of it, relative, 1.
    pub backlash_rel_spread: f64,
}

/// Friction with break-away and a pitch ripple.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionConfig {
    /// Break-away (static) friction over the Coulomb level, ≥ 1.
    pub breakaway_ratio: f64,
    /// Stribeck velocity, m/s.
    pub stribeck_velocity_m_per_s: f64,
    /// Smallest regularisation velocity of the friction's sign, m/s (raised
    /// per leg where the RK4 sub-step needs it).
    pub regularisation_m_per_s: f64,
    /// Friction ripple with the screw pitch, relative amplitude, 1.
    pub pitch_ripple_rel: f64,
}

/// The drive's velocity measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Period of the count differences, µs.
    pub velocity_sample_us: u32,
    /// Time constant of the velocity filter, µs (0: unfiltered).
    pub velocity_filter_us: f64,
}

/// Homing marks, index pulses and touch probes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarksConfig {
    /// Hysteresis band of each homing mark, m.
    pub hysteresis_m: f64,
    /// Repeatability of each switching point, standard deviation, m.
    pub repeatability_sigma_m: f64,
    /// Repeatability of the index pulse, standard deviation, counts.
    pub index_repeatability_sigma_counts: f64,
    /// Delay of the touch-probe latch after its input edge, µs.
    pub touch_probe_delay_us: f64,
}

/// When a drive acts inside the SYNC period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    /// A drive applies the RPDO of a SYNC this long after it, drawn per
    /// drive uniformly from [0, max], µs.
    pub rpdo_apply_delay_max_us: u32,
    /// A drive's TPDO carries the sample taken this long before the SYNC,
    /// drawn per drive uniformly from [0, max], µs.
    pub tpdo_sample_lead_max_us: u32,
}

/// Sensor mounting and measurement errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Standard deviation of each homing mark's mounting error along its leg, m.
    pub mark_mounting_sigma_m: f64,
    /// Standard deviation of the error of the mechanical calibration data, m.
    pub calibration_sigma_m: f64,
    /// The same in the ideal world (`world.ideal`), m.
    pub ideal_calibration_sigma_m: f64,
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
    /// No cycle for this long while no drive follows a master and one is
    /// stopping: the plant clocks the world itself, one tick a period in
    /// real time, until the stops end (docs/ARCHITECTURE.md, "Time model"),
    /// ms (0 ..= 60 000). Optional, default 300.
    #[serde(default = "default_free_run_after_ms")]
    pub free_run_after_ms: u64,
    /// A random initial pose is drawn uniformly from the workspace shrunk by
    /// this factor about its centre, 1 (0 < f ≤ 1).
    pub initial_pose_fraction: f64,
}

fn default_free_run_after_ms() -> u64 {
    300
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
        non_neg(
            "sensors.ideal_calibration_sigma_m",
            self.sensors.ideal_calibration_sigma_m,
        )?;
        if self.plant.free_run_after_ms > 60_000 {
            return Err(bad(
                "plant.free_run_after_ms",
                "expected at most 60 000 ms (a minute of a silent master)",
            ));
        }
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
        self.world
            .validate(self.drive.cycle_period_us)
            .map_err(|(f, m)| bad(&f, m))?;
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
                calibration_sigma_m: 1e-5,
                ideal_calibration_sigma_m: 2e-6,
            },
            plant: PlantConfig {
                substep_us: 250,
                stall_timeout_ms: 2000,
                startup_timeout_ms: 20_000,
                free_run_after_ms: default_free_run_after_ms(),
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
            world: WorldConfig {
                ideal: false,
                substep_us: 100,
                legs: LegMassConfig {
                    moving_mass_kg: 0.8,
                    moving_mass_rel_sigma: 0.1,
                    moving_mass_offset_m: 0.25,
                },
                current_loop: CurrentLoopConfig {
                    time_constant_us: 500.0,
                    time_constant_rel_spread: 0.2,
                    torque_constant_rel_sigma: 0.03,
                    ripple_rel_torque: 0.01,
                    ripple_per_rev: 24.0,
                    cogging_rel_rated: 0.005,
                    cogging_per_rev: 72.0,
                },
                transmission: TransmissionConfig {
                    stiffness_n_per_um: 100.0,
                    stiffness_rel_sigma: 0.1,
                    damping_ratio: 0.05,
                    backlash_um: 4.0,
                    backlash_rel_spread: 0.25,
                },
                friction: FrictionConfig {
                    breakaway_ratio: 1.3,
                    stribeck_velocity_m_per_s: 0.001,
                    regularisation_m_per_s: 1e-4,
                    pitch_ripple_rel: 0.05,
                },
                encoder: EncoderConfig {
                    velocity_sample_us: 125,
                    velocity_filter_us: 1000.0,
                },
                marks: MarksConfig {
                    hysteresis_m: 15e-6,
                    repeatability_sigma_m: 3e-6,
                    index_repeatability_sigma_counts: 0.2,
                    touch_probe_delay_us: 20.0,
                },
                timing: TimingConfig {
                    rpdo_apply_delay_max_us: 300,
                    tpdo_sample_lead_max_us: 125,
                },
            },
        }
    }
}

impl Config {
    /// This configuration with the ideal world (`world.ideal = true`).
    pub fn ideal(mut self) -> Config {
        self.world.ideal = true;
        self
    }

    /// The standard deviation of the calibration data's error in the world
    /// this configuration selects, m.
    pub fn calibration_sigma_m(&self) -> f64 {
        if self.world.ideal {
            self.sensors.ideal_calibration_sigma_m
        } else {
            self.sensors.calibration_sigma_m
        }
    }
}

impl WorldConfig {
    /// Every value in range; the error names the field (dotted path) and what
    /// was expected.
    fn validate(&self, cycle_period_us: u32) -> Result<(), (String, &'static str)> {
        let field = |f: &str| format!("world.{f}");
        let non_neg = |f: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err((field(f), "expected a finite number ≥ 0"))
            }
        };
        let positive = |f: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((field(f), "expected a finite number > 0"))
            }
        };
        let fraction = |f: &str, v: f64| {
            if v.is_finite() && (0.0..1.0).contains(&v) {
                Ok(())
            } else {
                Err((field(f), "expected a number in [0, 1)"))
            }
        };
        if self.substep_us == 0 || self.substep_us > 1000 {
            return Err((field("substep_us"), "expected 1 to 1000 µs"));
        }
        non_neg("legs.moving_mass_kg", self.legs.moving_mass_kg)?;
        fraction(
            "legs.moving_mass_rel_sigma",
            self.legs.moving_mass_rel_sigma / 3.0,
        )?;
        non_neg("legs.moving_mass_offset_m", self.legs.moving_mass_offset_m)?;
        if self.legs.moving_mass_offset_m >= 0.4 {
            return Err((
                field("legs.moving_mass_offset_m"),
                "expected less than 0.4 m (shorter than the shortest leg)",
            ));
        }
        let c = &self.current_loop;
        non_neg("current_loop.time_constant_us", c.time_constant_us)?;
        fraction(
            "current_loop.time_constant_rel_spread",
            c.time_constant_rel_spread,
        )?;
        fraction(
            "current_loop.torque_constant_rel_sigma",
            c.torque_constant_rel_sigma * 3.0,
        )?;
        fraction("current_loop.ripple_rel_torque", c.ripple_rel_torque)?;
        fraction("current_loop.cogging_rel_rated", c.cogging_rel_rated)?;
        positive("current_loop.ripple_per_rev", c.ripple_per_rev)?;
        positive("current_loop.cogging_per_rev", c.cogging_per_rev)?;
        let t = &self.transmission;
        positive("transmission.stiffness_n_per_um", t.stiffness_n_per_um)?;
        fraction(
            "transmission.stiffness_rel_sigma",
            t.stiffness_rel_sigma * 3.0,
        )?;
        non_neg("transmission.damping_ratio", t.damping_ratio)?;
        non_neg("transmission.backlash_um", t.backlash_um)?;
        fraction("transmission.backlash_rel_spread", t.backlash_rel_spread)?;
        let f = &self.friction;
        if !(f.breakaway_ratio.is_finite() && f.breakaway_ratio >= 1.0) {
            return Err((field("friction.breakaway_ratio"), "expected a number ≥ 1"));
        }
        positive(
            "friction.stribeck_velocity_m_per_s",
            f.stribeck_velocity_m_per_s,
        )?;
        positive("friction.regularisation_m_per_s", f.regularisation_m_per_s)?;
        fraction("friction.pitch_ripple_rel", f.pitch_ripple_rel)?;
        if self.encoder.velocity_sample_us == 0 {
            return Err((
                field("encoder.velocity_sample_us"),
                "expected at least 1 µs",
            ));
        }
        non_neg(
            "encoder.velocity_filter_us",
            self.encoder.velocity_filter_us,
        )?;
        let m = &self.marks;
        non_neg("marks.hysteresis_m", m.hysteresis_m)?;
        non_neg("marks.repeatability_sigma_m", m.repeatability_sigma_m)?;
        non_neg(
            "marks.index_repeatability_sigma_counts",
            m.index_repeatability_sigma_counts,
        )?;
        non_neg("marks.touch_probe_delay_us", m.touch_probe_delay_us)?;
        let half = cycle_period_us / 2;
        if self.timing.rpdo_apply_delay_max_us > half {
            return Err((
                field("timing.rpdo_apply_delay_max_us"),
                "expected at most half of drive.cycle_period_us",
            ));
        }
        if self.timing.tpdo_sample_lead_max_us > half {
            return Err((
                field("timing.tpdo_sample_lead_max_us"),
                "expected at most half of drive.cycle_period_us",
            ));
        }
        Ok(())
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
