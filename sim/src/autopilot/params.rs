//! The parameter table (PARAM_SET, PARAM_REQUEST_*): names, ranges, and
//! the tilt and speed limits that reach the controller.

use super::*;

/// Name and accepted range of a parameter, in table order.
pub(super) struct ParamSpec {
    pub(super) name: &'static str,
    pub(super) min: f32,
    pub(super) max: f32,
}

pub(super) const PARAM_SPECS: [ParamSpec; 8] = [
    ParamSpec {
        name: "COM_OF_LOSS_T",
        min: 0.0,
        max: 60.0,
    },
    ParamSpec {
        name: "COM_DISARM_LAND",
        min: 0.0,
        max: 20.0,
    },
    ParamSpec {
        name: "COM_DISARM_PRFLT",
        min: 0.0,
        max: 60.0,
    },
    ParamSpec {
        name: "MPC_TILTMAX_AIR",
        min: 1.0,
        max: 89.0,
    },
    ParamSpec {
        name: "MPC_XY_VEL_MAX",
        min: 0.1,
        max: 50.0,
    },
    ParamSpec {
        name: "MPC_LAND_SPEED",
        min: 0.1,
        max: 5.0,
    },
    ParamSpec {
        name: "MIS_TAKEOFF_ALT",
        min: 1.0,
        max: 500.0,
    },
    ParamSpec {
        name: "RTL_RETURN_ALT",
        min: 0.0,
        max: 500.0,
    },
];

/// Why PARAM_SET was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("no parameter named {0:?}")]
    Unknown(String),
    #[error("parameter {name} must be {what}, got {value}")]
    OutOfRange {
        name: &'static str,
        what: &'static str,
        value: f32,
    },
}

impl Autopilot {
    /// The parameter table, in index order (PARAM_VALUE's `param_index`).
    pub fn params(&self) -> &[(&'static str, f32)] {
        &self.params
    }

    /// A parameter's value.
    pub fn param(&self, name: &str) -> Option<f32> {
        self.params.iter().find(|p| p.0 == name).map(|p| p.1)
    }

    pub(super) fn p(&self, name: &str) -> f64 {
        self.param(name).expect("parameter in the table") as f64
    }

    /// Sets a parameter; returns its index and the value now stored.
    pub fn set_param(&mut self, name: &str, value: f32) -> Result<(usize, f32), ParamError> {
        let idx = self
            .params
            .iter()
            .position(|p| p.0 == name)
            .ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let spec = &PARAM_SPECS[idx];
        if !(value.is_finite() && value >= spec.min && value <= spec.max) {
            return Err(ParamError::OutOfRange {
                name: spec.name,
                what: "finite and within its range",
                value,
            });
        }
        self.params[idx].1 = value;
        if matches!(spec.name, "MPC_TILTMAX_AIR" | "MPC_XY_VEL_MAX") {
            self.limits_changed = true;
        }
        Ok((idx, value))
    }

    /// Hands `MPC_TILTMAX_AIR` and `MPC_XY_VEL_MAX` to the controller. The
    /// parameter ranges lie inside what the controller accepts, so a refusal
    /// is a bug of the tables; it is said, and the parameters go back to
    /// what the controller flies, so they never report a limit not in force.
    pub(super) fn apply_limits(&mut self, sitl: &mut Sitl) {
        let (tilt, vel) = (self.p("MPC_TILTMAX_AIR"), self.p("MPC_XY_VEL_MAX"));
        if let Err(e) = sitl.controller_mut().set_limits(tilt, vel) {
            let cp = sitl.controller().params();
            let (tilt, vel) = (cp.tilt_max_deg as f32, cp.xy_vel_max_mps as f32);
            for p in &mut self.params {
                match p.0 {
                    "MPC_TILTMAX_AIR" => p.1 = tilt,
                    "MPC_XY_VEL_MAX" => p.1 = vel,
                    _ => {}
                }
            }
            self.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                format!("tilt/speed limits refused by the controller: {e}"),
            );
        }
    }
}
