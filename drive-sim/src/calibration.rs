//! The mechanical calibration data (what a fitter would measure on the real
//! machine) and the world's truth metadata (what only evaluation may read).
//!
//! # The reference index pulse (the definition the gateway relies on)
//!
//! For each drive, the *reference index pulse* is the **first index pulse met
//! when the leg is shortened across its homing-mark edge, coming from the
//! mark's "1" side** (the mark reads 1 while the leg is longer than its edge):
//! the largest leg length strictly below the edge at which the motor's index
//! pulse fires. The calibration data gives that leg length, in metres, with
//! a seeded measurement error (`sensors.calibration_sigma_m`, default 2 µm).
//! The gateway crosses the mark from 1 to 0 (shortening), catches
//! the next index pulse with the touch probe (0x60B8 source: zero impulse),
//! and sets the encoder origin so that the count there equals
//! `reference_index_length_m · counts_per_rev / screw_lead_m`.
//!
//! Files: [`CalibrationData::to_toml`] is the table for the gateway's
//! configuration; [`truth_meta_toml`] is for evaluation only (true values,
//! errors, power-on angles) and is written next to the truth log.

use crate::world::World;
use serde::{Deserialize, Serialize};

/// The mechanical calibration data of the four drives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationData {
    /// One entry per drive, node 1..=4.
    pub drives: Vec<DriveCalibration>,
}

/// One drive's calibration entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveCalibration {
    /// CANopen node-ID (= leg number).
    pub node: u8,
    /// Measured leg length at the reference index pulse, m.
    pub reference_index_length_m: f64,
}

impl CalibrationData {
    /// The calibration data of a world (measured values, with their error).
    pub fn of(world: &World) -> CalibrationData {
        CalibrationData {
            drives: (0..4)
                .map(|i| DriveCalibration {
                    node: i as u8 + 1,
                    reference_index_length_m: world.leg(i).reference_index_measured_m,
                })
                .collect(),
        }
    }

    /// The table as a commented TOML document.
    pub fn to_toml(&self) -> String {
        let mut s = String::from(
            "# Mechanical calibration data of the simulated drives (drive-sim).\n\
             # reference_index_length_m: the leg length, m, of the first index pulse met\n\
             # when the leg is shortened across its homing-mark edge from the mark's \"1\"\n\
             # (long) side, as measured (with a small measurement error). The gateway sets\n\
             # the encoder origin so that the count there equals this length in counts\n\
             # (length * counts_per_rev / screw_lead_m).\n",
        );
        for d in &self.drives {
            s.push_str(&format!(
                "\n[[drives]]\nnode = {}\nreference_index_length_m = {:?}\n",
                d.node, d.reference_index_length_m
            ));
        }
        s
    }
}

/// The world's truth for evaluation: seed, initial pose, true parameters and
/// per leg the home length, mark edge, index phase, the reference pulse's true
/// and measured lengths and the error in counts. Not for the gateway.
pub fn truth_meta_toml(world: &World, seed: u64, power_on_angles_rad: [f64; 4]) -> String {
    let p = world.initial_pose();
    let params = world.true_params();
    let cpr = f64::from(params.dynamics.encoder_counts_per_rev);
    let mut s = format!(
        "# Ground truth of one simulated world (evaluation only; never read by the gateway).\n\
         seed = {seed}\n# The world: \"realistic\" (drive-sim's physics and sensor effects) or \"ideal\"\n\
         # (the rigid model plant with exact sensors).\nworld = \"{}\"\n\n[initial_pose]\nx_m = {:?}\ny_m = {:?}\nphi_rad = {:?}\n",
        world.kind(),
        p.x_m,
        p.y_m,
        p.phi_rad
    );
    for (i, angle) in power_on_angles_rad.iter().enumerate() {
        let l = world.leg(i);
        let err = l.reference_index_measured_m - l.reference_index_length_m;
        s.push_str(&format!(
            "\n[[legs]]\nnode = {}\nhome_length_m = {:?}\nmark_edge_length_m = {:?}\nindex_phase_rad = {:?}\n\
             reference_index_length_m = {:?}\nreference_index_measured_m = {:?}\nreference_error_m = {:?}\n\
             reference_error_counts = {:?}\npower_on_motor_angle_rad = {:?}\n",
            i + 1,
            l.home_length_m,
            l.mark.edge_length_m,
            l.index_phase_rad,
            l.reference_index_length_m,
            l.reference_index_measured_m,
            err,
            err * cpr / l.screw.lead_m,
            angle,
        ));
        if l.mark_hysteresis_m > 0.0 {
            s.push_str(&format!("mark_hysteresis_m = {:?}\n", l.mark_hysteresis_m));
        }
        if let Some(d) = world.drive_truth() {
            let d = d[i];
            let ph = &d.physics;
            s.push_str(&format!(
                "moving_mass_kg = {:?}\ncurrent_loop_s = {:?}\ntorque_constant_ratio = {:?}\n\
                 stiffness_n_per_m = {:?}\nbacklash_m = {:?}\nbreakaway_n = {:?}\n\
                 friction_regularisation_m_per_s = {:?}\nrpdo_apply_delay_us = {:?}\n\
                 tpdo_sample_lead_us = {:?}\n",
                ph.moving_mass_kg,
                ph.current_loop_s,
                ph.torque_constant_ratio,
                ph.stiffness_n_per_m,
                ph.backlash_m,
                ph.breakaway_n,
                ph.regularisation_m_per_s,
                d.rpdo_apply_delay_ns as f64 / 1000.0,
                d.tpdo_sample_lead_ns as f64 / 1000.0,
            ));
        }
    }
    s.push_str("\n# True robot parameters (the nominal ones perturbed by the seed).\n");
    match toml::to_string(&TrueParams {
        robot: params.clone(),
    }) {
        Ok(t) => s.push_str(&t),
        Err(e) => s.push_str(&format!("# (could not serialise: {e})\n")),
    }
    s
}

#[derive(Serialize)]
struct TrueParams {
    robot: robot::RobotParams,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::world::InitialPose;

    #[test]
    fn calibration_table_round_trips_and_has_four_drives() {
        let w = World::new(&Config::default_config(), 11, InitialPose::Random).unwrap();
        let c = CalibrationData::of(&w);
        assert_eq!(c.drives.len(), 4);
        let back: CalibrationData = toml::from_str(&c.to_toml()).unwrap();
        assert_eq!(back, c);
        let meta = truth_meta_toml(&w, 11, [0.0; 4]);
        let v: toml::Value = toml::from_str(&meta).unwrap();
        assert_eq!(v["legs"].as_array().map(Vec::len), Some(4));
    }
}
