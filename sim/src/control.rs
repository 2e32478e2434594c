//! The SITL vehicle's autopilot: a PX4-like multicopter cascade (thesis
//! chapter 4, hierarchical attitude and position control, section 4.2).
//!
//! It owns the controller's gains and limits ([`ControllerParams`]), its
//! memory (integrators, held set-points, derivative filters) and the path
//! from an offboard set-point ([`Setpoint`]: position and/or velocity, and
//! yaw, like PX4's SET_POSITION_TARGET_LOCAL_NED) to four motor thrust
//! commands:
//!
//! position P -> velocity PID -> acceleration -> thrust vector with
//! tilt-angle saturation (thesis 4.3, PX4 `MPC_TILTMAX_AIR`, which keeps the
//! row in the downward camera's view) -> attitude set-point -> attitude P on
//! the quaternion error -> body-rate PID -> quad-X mixer.
//!
//! The velocity and rate integrators use back-calculation anti-windup (thesis
//! 4.4, figure 4.3): while the output is saturated, each integrator is
//! driven by `K_aw * (saturated - unsaturated)` besides its error, so it
//! stops winding up instead of overshooting when the saturation ends.
//!
//! The controller sees only an [`EstimatedState`], never the truth, so that
//! the GNSS-error model can feed it estimates. It runs at the fixed rate
//! `ControllerParams::rate_hz`; the caller steps the vehicle by
//! [`Controller::dt_s`] between calls. Motor thrusts are in newtons (the
//! controller knows the airframe's mass, inertia and geometry, as PX4 knows
//! its hover thrust and mixer).

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use crate::dynamics::{Airframe, VehicleState, GRAVITY_MPS2};

/// Gains and limits of the cascade. Names follow PX4's parameters where
/// one exists (given in each field's doc); angles are in degrees here, as in
/// every RowPilot configuration, and radians inside the controller.
///
/// The rate-loop gains are in physical units (angular acceleration per rad/s
/// of rate error) rather than PX4's normalised torque, so they do not depend
/// on the airframe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerParams {
    /// Rate the whole cascade runs at [Hz].
    pub rate_hz: f64,

    /// Horizontal position gain [(m/s)/m] (`MPC_XY_P`).
    pub xy_p: f64,
    /// Vertical position gain [(m/s)/m] (`MPC_Z_P`).
    pub z_p: f64,

    /// Horizontal velocity proportional gain [(m/s^2)/(m/s)]
    /// (`MPC_XY_VEL_P_ACC`).
    pub xy_vel_p: f64,
    /// Horizontal velocity integral gain [(m/s^2)/m] (`MPC_XY_VEL_I_ACC`).
    pub xy_vel_i: f64,
    /// Horizontal velocity derivative gain [(m/s^2)/(m/s^2)]
    /// (`MPC_XY_VEL_D_ACC`), on the measured acceleration.
    pub xy_vel_d: f64,
    /// Vertical velocity proportional gain [(m/s^2)/(m/s)]
    /// (`MPC_Z_VEL_P_ACC`).
    pub z_vel_p: f64,
    /// Vertical velocity integral gain [(m/s^2)/m] (`MPC_Z_VEL_I_ACC`).
    pub z_vel_i: f64,
    /// Vertical velocity derivative gain [(m/s^2)/(m/s^2)]
    /// (`MPC_Z_VEL_D_ACC`).
    pub z_vel_d: f64,
    /// Cut-off of the low-pass filter on the velocity derivative [Hz]
    /// (`MPC_VELD_LP`).
    pub vel_d_cutoff_hz: f64,

    /// Largest horizontal speed set-point [m/s] (`MPC_XY_VEL_MAX`).
    pub xy_vel_max_mps: f64,
    /// Largest climb rate set-point [m/s] (`MPC_Z_VEL_MAX_UP`).
    pub z_vel_max_up_mps: f64,
    /// Largest descent rate set-point [m/s] (`MPC_Z_VEL_MAX_DN`).
    pub z_vel_max_dn_mps: f64,
    /// Largest tilt of the thrust vector from the vertical [deg]
    /// (`MPC_TILTMAX_AIR`); thesis section 4.3: the camera must keep the row
    /// in view.
    pub tilt_max_deg: f64,
    /// Smallest collective thrust, as a fraction of all motors at full
    /// thrust (`MPC_THR_MIN`); keeps attitude control alive in descents.
    pub thr_min: f64,
    /// Largest collective thrust, same fraction (`MPC_THR_MAX`).
    pub thr_max: f64,

    /// Back-calculation anti-windup on the velocity and rate integrators
    /// (thesis 4.4). Off only to show what it is for.
    pub anti_windup: bool,
    /// Back-calculation gain of the velocity integrators [1/s]: the
    /// inverse of the tracking time constant. The default is PX4's
    /// `2 * MPC_XY_VEL_I_ACC / MPC_XY_VEL_P_ACC`; larger values cut the
    /// overshoot of saturated steps further but leave the integrator wound
    /// the other way, and its slow (~4.5 s) decay lengthens settling.
    pub vel_aw_gain_per_s: f64,
    /// Back-calculation gain of the rate integrators [1/s].
    pub rate_aw_gain_per_s: f64,

    /// Roll attitude gain [(rad/s)/rad] (`MC_ROLL_P`).
    pub roll_p: f64,
    /// Pitch attitude gain [(rad/s)/rad] (`MC_PITCH_P`).
    pub pitch_p: f64,
    /// Yaw attitude gain [(rad/s)/rad] (`MC_YAW_P`).
    pub yaw_p: f64,
    /// Share of the attitude error's yaw part corrected together with the
    /// tilt, in [0, 1] (`MC_YAW_WEIGHT`): a large heading change never
    /// costs tilt authority. `yaw_p` is divided by it, so the yaw response
    /// keeps its gain near the set-point.
    pub yaw_weight: f64,
    /// Largest roll and pitch rate set-point [deg/s] (`MC_ROLLRATE_MAX`,
    /// `MC_PITCHRATE_MAX`).
    pub roll_pitch_rate_max_deg_s: f64,
    /// Largest yaw rate set-point [deg/s] (`MC_YAWRATE_MAX`).
    pub yaw_rate_max_deg_s: f64,

    /// Rate proportional gains about body x, y, z [(rad/s^2)/(rad/s)]
    /// (`MC_*RATE_P`, in physical units). Roll and pitch are stiff so that
    /// the tilt stops at its limit after a fast reversal (at 20 the tilt
    /// overshoots its set-point by about 4 deg).
    pub rate_p: [f64; 3],
    /// Rate integral gains [(rad/s^2)/rad] (`MC_*RATE_I`). I/P about 1/s,
    /// as PX4's defaults: a lower ratio leaves what transients integrate in
    /// the integrator for tens of seconds, a steady attitude error.
    pub rate_i: [f64; 3],
    /// Rate derivative gains [(rad/s^2)/(rad/s^2)] (`MC_*RATE_D`), on the
    /// measured angular acceleration.
    pub rate_d: [f64; 3],
    /// Cut-off of the low-pass filter on the rate derivative [Hz]
    /// (`MC_DTERM_CUTOFF`).
    pub rate_d_cutoff_hz: f64,
}

impl Default for ControllerParams {
    fn default() -> Self {
        ControllerParams {
            rate_hz: 250.0,
            xy_p: 0.95,
            z_p: 1.0,
            xy_vel_p: 1.8,
            xy_vel_i: 0.4,
            xy_vel_d: 0.2,
            z_vel_p: 4.0,
            z_vel_i: 2.0,
            z_vel_d: 0.0,
            vel_d_cutoff_hz: 5.0,
            xy_vel_max_mps: 12.0,
            z_vel_max_up_mps: 3.0,
            z_vel_max_dn_mps: 1.5,
            tilt_max_deg: 35.0,
            thr_min: 0.12,
            thr_max: 1.0,
            anti_windup: true,
            vel_aw_gain_per_s: 0.44,
            rate_aw_gain_per_s: 5.0,
            roll_p: 6.5,
            pitch_p: 6.5,
            yaw_p: 2.8,
            yaw_weight: 0.4,
            roll_pitch_rate_max_deg_s: 220.0,
            yaw_rate_max_deg_s: 200.0,
            rate_p: [40.0, 40.0, 8.0],
            rate_i: [40.0, 40.0, 8.0],
            rate_d: [0.0, 0.0, 0.0],
            rate_d_cutoff_hz: 30.0,
        }
    }
}

/// A controller parameter that cannot work.
pub type ControllerParamsError = rowpilot_core::OutOfRange;

impl ControllerParams {
    /// Checks signs and ranges; a zero gain is allowed (it turns a term off).
    pub fn validate(&self) -> Result<(), ControllerParamsError> {
        let err =
            |field: &'static str, value, what| Err(ControllerParamsError::new(field, what, value));
        let positive: [(&'static str, f64); 9] = [
            ("rate_hz", self.rate_hz),
            ("vel_d_cutoff_hz", self.vel_d_cutoff_hz),
            ("rate_d_cutoff_hz", self.rate_d_cutoff_hz),
            ("xy_vel_max_mps", self.xy_vel_max_mps),
            ("z_vel_max_up_mps", self.z_vel_max_up_mps),
            ("z_vel_max_dn_mps", self.z_vel_max_dn_mps),
            ("roll_pitch_rate_max_deg_s", self.roll_pitch_rate_max_deg_s),
            ("yaw_rate_max_deg_s", self.yaw_rate_max_deg_s),
            ("roll_p", self.roll_p),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return err(field, v, "finite and > 0");
            }
        }
        let gains = [
            ("xy_p", self.xy_p),
            ("z_p", self.z_p),
            ("xy_vel_p", self.xy_vel_p),
            ("xy_vel_i", self.xy_vel_i),
            ("xy_vel_d", self.xy_vel_d),
            ("z_vel_p", self.z_vel_p),
            ("z_vel_i", self.z_vel_i),
            ("z_vel_d", self.z_vel_d),
            ("vel_aw_gain_per_s", self.vel_aw_gain_per_s),
            ("rate_aw_gain_per_s", self.rate_aw_gain_per_s),
            ("pitch_p", self.pitch_p),
            ("yaw_p", self.yaw_p),
        ];
        let arrays = [
            ("rate_p", self.rate_p),
            ("rate_i", self.rate_i),
            ("rate_d", self.rate_d),
        ];
        let all = gains.into_iter().chain(
            arrays
                .iter()
                .flat_map(|(f, a)| a.iter().map(move |v| (*f, *v))),
        );
        for (field, v) in all {
            if !(v.is_finite() && v >= 0.0) {
                return err(field, v, "finite and >= 0");
            }
        }
        if !(self.yaw_weight >= 0.0 && self.yaw_weight <= 1.0) {
            return err("yaw_weight", self.yaw_weight, "in [0, 1]");
        }
        if !(self.tilt_max_deg > 0.0 && self.tilt_max_deg < 90.0) {
            return err("tilt_max_deg", self.tilt_max_deg, "in (0, 90)");
        }
        if !(self.thr_min >= 0.0 && self.thr_min < 1.0) {
            return err("thr_min", self.thr_min, "in [0, 1)");
        }
        if !(self.thr_max > self.thr_min && self.thr_max <= 1.0) {
            return err("thr_max", self.thr_max, "in (thr_min, 1]");
        }
        Ok(())
    }
}

/// What the controller believes the vehicle's state is (from the
/// estimator, or the truth when there is no error model).
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatedState {
    /// Position in local NED [m].
    pub position_ned_m: Vector3<f64>,
    /// Velocity in NED [m/s].
    pub velocity_ned_mps: Vector3<f64>,
    /// Rotation body -> NED.
    pub attitude: UnitQuaternion<f64>,
    /// Body rates, body axes [rad/s] (the gyro).
    pub body_rates_radps: Vector3<f64>,
}

impl From<&VehicleState> for EstimatedState {
    /// A perfect estimate.
    fn from(s: &VehicleState) -> Self {
        EstimatedState {
            position_ned_m: s.position_ned_m,
            velocity_ned_mps: s.velocity_ned_mps,
            attitude: s.attitude,
            body_rates_radps: s.body_rates_radps,
        }
    }
}

/// An offboard set-point, like PX4's: each part optional.
///
/// - position only: go there and hold;
/// - velocity only: fly that velocity;
/// - both: track the position with the velocity as feed-forward;
/// - neither: hold the position where the vehicle was when the set-point
///   lost both;
/// - no yaw: hold the heading the vehicle had when yaw was dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Setpoint {
    /// Target position in local NED [m].
    pub position_ned_m: Option<Vector3<f64>>,
    /// Target (or feed-forward) velocity in NED [m/s].
    pub velocity_ned_mps: Option<Vector3<f64>>,
    /// Target heading from North, clockwise [rad].
    pub yaw_rad: Option<f64>,
}

impl Setpoint {
    /// Go to and hold `position_ned_m`.
    pub fn position(position_ned_m: Vector3<f64>) -> Self {
        Setpoint {
            position_ned_m: Some(position_ned_m),
            ..Default::default()
        }
    }

    /// Fly at `velocity_ned_mps`.
    pub fn velocity(velocity_ned_mps: Vector3<f64>) -> Self {
        Setpoint {
            velocity_ned_mps: Some(velocity_ned_mps),
            ..Default::default()
        }
    }

    /// The same set-point with a heading [rad].
    pub fn with_yaw(mut self, yaw_rad: f64) -> Self {
        self.yaw_rad = Some(yaw_rad);
        self
    }
}

/// What the cascade computed in its last update, for logs and tests.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlStatus {
    /// Velocity set-point after the speed limits [m/s].
    pub velocity_setpoint_ned_mps: Vector3<f64>,
    /// Acceleration the velocity PID asked for [m/s^2].
    pub acceleration_unsaturated_ned_mps2: Vector3<f64>,
    /// Acceleration left after the tilt and thrust limits [m/s^2].
    pub acceleration_setpoint_ned_mps2: Vector3<f64>,
    /// Attitude set-point, body -> NED.
    pub attitude_setpoint: UnitQuaternion<f64>,
    /// Collective thrust set-point [N].
    pub thrust_setpoint_n: f64,
    /// Body rate set-point [rad/s].
    pub body_rate_setpoint_radps: Vector3<f64>,
    /// The tilt limit cut the horizontal acceleration.
    pub tilt_saturated: bool,
    /// The collective thrust limits cut the vertical acceleration.
    pub thrust_saturated: bool,
    /// The mixer could not give the torque asked for.
    pub motors_saturated: bool,
    /// The motor thrust commands sent [N].
    pub motor_cmds_n: [f64; 4],
}

/// The cascade and its memory.
#[derive(Debug, Clone)]
pub struct Controller {
    params: ControllerParams,
    mass_kg: f64,
    inertia: Vector3<f64>,
    max_thrust_per_motor_n: f64,
    allocation: Matrix4<f64>,
    allocation_inv: Matrix4<f64>,
    dt_s: f64,
    tilt_max_rad: f64,
    /// Velocity integrators, as acceleration [m/s^2].
    vel_int: Vector3<f64>,
    /// Rate integrators, as angular acceleration [rad/s^2].
    rate_int: Vector3<f64>,
    prev_vel: Option<Vector3<f64>>,
    vel_dot: Vector3<f64>,
    prev_rates: Option<Vector3<f64>>,
    rates_dot: Vector3<f64>,
    hold_position: Option<Vector3<f64>>,
    hold_yaw: Option<f64>,
    status: ControlStatus,
}

impl Controller {
    /// A controller for `airframe` with `params`, integrators at zero.
    pub fn new(
        params: ControllerParams,
        airframe: &Airframe,
    ) -> Result<Self, ControllerParamsError> {
        params.validate()?;
        let allocation = airframe.allocation_matrix();
        let allocation_inv = allocation
            .try_inverse()
            .expect("a validated quad-X airframe has an invertible mixer");
        Ok(Controller {
            dt_s: 1.0 / params.rate_hz,
            tilt_max_rad: params.tilt_max_deg.to_radians(),
            params,
            mass_kg: airframe.mass_kg,
            inertia: airframe.inertia(),
            max_thrust_per_motor_n: airframe.max_thrust_per_motor_n,
            allocation,
            allocation_inv,
            vel_int: Vector3::zeros(),
            rate_int: Vector3::zeros(),
            prev_vel: None,
            vel_dot: Vector3::zeros(),
            prev_rates: None,
            rates_dot: Vector3::zeros(),
            hold_position: None,
            hold_yaw: None,
            status: ControlStatus {
                velocity_setpoint_ned_mps: Vector3::zeros(),
                acceleration_unsaturated_ned_mps2: Vector3::zeros(),
                acceleration_setpoint_ned_mps2: Vector3::zeros(),
                attitude_setpoint: UnitQuaternion::identity(),
                thrust_setpoint_n: 0.0,
                body_rate_setpoint_radps: Vector3::zeros(),
                tilt_saturated: false,
                thrust_saturated: false,
                motors_saturated: false,
                motor_cmds_n: [0.0; 4],
            },
        })
    }

    /// The fixed period between updates [s].
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The parameters in use.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// What the last update computed.
    pub fn status(&self) -> &ControlStatus {
        &self.status
    }

    /// Velocity integrators [m/s^2] (NED).
    pub fn velocity_integrator(&self) -> Vector3<f64> {
        self.vel_int
    }

    /// Changes the tilt limit [deg] (`MPC_TILTMAX_AIR`) and the horizontal
    /// speed limit [m/s] (`MPC_XY_VEL_MAX`) in flight, from the next update
    /// on; the other parameters stay. Values [`ControllerParams::validate`]
    /// refuses are refused and nothing changes.
    pub fn set_limits(
        &mut self,
        tilt_max_deg: f64,
        xy_vel_max_mps: f64,
    ) -> Result<(), ControllerParamsError> {
        let params = ControllerParams {
            tilt_max_deg,
            xy_vel_max_mps,
            ..self.params.clone()
        };
        params.validate()?;
        self.tilt_max_rad = tilt_max_deg.to_radians();
        self.params = params;
        Ok(())
    }

    /// Forgets integrators, filters and held set-points (e.g. on arming).
    pub fn reset(&mut self) {
        self.vel_int = Vector3::zeros();
        self.rate_int = Vector3::zeros();
        self.prev_vel = None;
        self.vel_dot = Vector3::zeros();
        self.prev_rates = None;
        self.rates_dot = Vector3::zeros();
        self.hold_position = None;
        self.hold_yaw = None;
    }

    /// One period of the cascade: from the estimate and the set-point to
    /// the motor thrust commands [N], in motor order.
    pub fn update(&mut self, est: &EstimatedState, sp: &Setpoint) -> [f64; 4] {
        let vel_sp = self.position_control(est, sp);
        let (accel_sp, thrust_vec) = self.velocity_control(est, &vel_sp);
        let yaw_sp = match sp.yaw_rad {
            Some(y) => {
                self.hold_yaw = None;
                y
            }
            None => *self
                .hold_yaw
                .get_or_insert_with(|| est.attitude.euler_angles().2),
        };
        let att_sp = attitude_from_thrust(&thrust_vec, yaw_sp);
        let rate_sp = self.attitude_control(&est.attitude, &att_sp);
        let collective_n = thrust_vec.norm();
        let torque = self.rate_control(est, &rate_sp);
        let (cmds, achieved_torque) = self.mix(collective_n, &torque.0);
        self.rate_anti_windup(&torque, &achieved_torque, &est.body_rates_radps);

        let st = &mut self.status;
        st.velocity_setpoint_ned_mps = vel_sp;
        st.acceleration_setpoint_ned_mps2 = accel_sp;
        st.attitude_setpoint = att_sp;
        st.thrust_setpoint_n = collective_n;
        st.body_rate_setpoint_radps = rate_sp;
        st.motor_cmds_n = cmds;
        cmds
    }

    /// Position P with velocity feed-forward and the speed limits.
    fn position_control(&mut self, est: &EstimatedState, sp: &Setpoint) -> Vector3<f64> {
        let p = &self.params;
        let pos_sp = match (sp.position_ned_m, sp.velocity_ned_mps) {
            (Some(pos), _) => {
                self.hold_position = None;
                Some(pos)
            }
            (None, Some(_)) => {
                self.hold_position = None;
                None
            }
            (None, None) => Some(*self.hold_position.get_or_insert(est.position_ned_m)),
        };
        let mut vel_sp = sp.velocity_ned_mps.unwrap_or_else(Vector3::zeros);
        if let Some(pos) = pos_sp {
            let err = pos - est.position_ned_m;
            vel_sp += Vector3::new(p.xy_p * err.x, p.xy_p * err.y, p.z_p * err.z);
        }
        let xy = vel_sp.xy();
        let speed = xy.norm();
        if speed > p.xy_vel_max_mps {
            let xy = xy * (p.xy_vel_max_mps / speed);
            vel_sp.x = xy.x;
            vel_sp.y = xy.y;
        }
        vel_sp.z = vel_sp.z.clamp(-p.z_vel_max_up_mps, p.z_vel_max_dn_mps);
        vel_sp
    }

    /// Velocity PID, then the thrust vector limited in tilt and magnitude.
    /// Returns the achievable acceleration and the thrust force [N] in NED.
    fn velocity_control(
        &mut self,
        est: &EstimatedState,
        vel_sp: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let p = &self.params;
        let dt = self.dt_s;
        let vel = est.velocity_ned_mps;
        // Derivative on the measurement (as PX4): a set-point step does not
        // kick the output.
        if let Some(prev) = self.prev_vel {
            let raw = (vel - prev) / dt;
            self.vel_dot += (raw - self.vel_dot) * low_pass_alpha(p.vel_d_cutoff_hz, dt);
        }
        self.prev_vel = Some(vel);

        let kp = Vector3::new(p.xy_vel_p, p.xy_vel_p, p.z_vel_p);
        let ki = Vector3::new(p.xy_vel_i, p.xy_vel_i, p.z_vel_i);
        let kd = Vector3::new(p.xy_vel_d, p.xy_vel_d, p.z_vel_d);
        let err = vel_sp - vel;
        let accel = kp.component_mul(&err) + self.vel_int - kd.component_mul(&self.vel_dot);

        // m a = F + m g e3, so the thrust force asked for is m (a - g e3).
        let m = self.mass_kg;
        let f = (accel - Vector3::new(0.0, 0.0, GRAVITY_MPS2)) * m;
        let total_max = 4.0 * self.max_thrust_per_motor_n;
        let (t_min, t_max) = (p.thr_min * total_max, p.thr_max * total_max);

        // Vertical first (altitude has priority, as in PX4), then the tilt
        // limit on the horizontal part (thesis 4.3), then what thrust is left.
        let fz = f.z.clamp(-t_max, -t_min);
        let thrust_saturated = fz != f.z;
        let fxy = f.xy();
        let xy_max =
            (fz.abs() * self.tilt_max_rad.tan()).min((t_max * t_max - fz * fz).max(0.0).sqrt());
        let fxy_norm = fxy.norm();
        let tilt_saturated = fxy_norm > xy_max;
        let fxy = if tilt_saturated {
            fxy * (xy_max / fxy_norm)
        } else {
            fxy
        };
        let thrust_vec = Vector3::new(fxy.x, fxy.y, fz);
        let accel_sat = thrust_vec / m + Vector3::new(0.0, 0.0, GRAVITY_MPS2);

        // Back-calculation (thesis figure 4.3): the saturation error bleeds the
        // integrator so it tracks what the vehicle can actually do.
        let mut d_int = ki.component_mul(&err);
        if p.anti_windup {
            d_int += (accel_sat - accel) * p.vel_aw_gain_per_s;
        }
        self.vel_int += d_int * dt;

        self.status.acceleration_unsaturated_ned_mps2 = accel;
        self.status.tilt_saturated = tilt_saturated;
        self.status.thrust_saturated = thrust_saturated;
        (accel_sat, thrust_vec)
    }

    /// Attitude P on the quaternion error (PX4's `AttitudeControl`): tilt is
    /// corrected along the shortest arc first and yaw only with the weight
    /// `yaw_weight`, so a large heading change never costs tilt
    /// authority. Quaternion algebra as in thesis eqs. (1.16)-(1.18).
    fn attitude_control(&self, q: &UnitQuaternion<f64>, qd: &UnitQuaternion<f64>) -> Vector3<f64> {
        let p = &self.params;
        let e_z = q * Vector3::z();
        let e_z_d = qd * Vector3::z();
        // Reduced set-point: the current attitude tilted onto the desired
        // thrust axis, heading untouched.
        let qd_red = match UnitQuaternion::rotation_between(&e_z, &e_z_d) {
            Some(tilt) if e_z.dot(&e_z_d) > -0.999 => tilt * q,
            _ => *qd,
        };
        let yaw_w = p.yaw_weight.clamp(0.0, 1.0);
        let mut q_mix = (qd_red.inverse() * qd).into_inner();
        if q_mix.w < 0.0 {
            q_mix = -q_mix;
        }
        let w = q_mix.w.clamp(-1.0, 1.0);
        let z = q_mix.k.clamp(-1.0, 1.0);
        let q_mix =
            nalgebra::Quaternion::new((yaw_w * w.acos()).cos(), 0.0, 0.0, (yaw_w * z.asin()).sin());
        let qd = qd_red * UnitQuaternion::from_quaternion(q_mix);
        let mut qe = (q.inverse() * qd).into_inner();
        if qe.w < 0.0 {
            qe = -qe;
        }
        let eq = qe.imag() * 2.0;
        let yaw_gain = if yaw_w > 1e-4 {
            p.yaw_p / yaw_w
        } else {
            p.yaw_p
        };
        let gains = Vector3::new(p.roll_p, p.pitch_p, yaw_gain);
        let mut rate_sp = eq.component_mul(&gains);
        let rp_max = p.roll_pitch_rate_max_deg_s.to_radians();
        let y_max = p.yaw_rate_max_deg_s.to_radians();
        rate_sp.x = rate_sp.x.clamp(-rp_max, rp_max);
        rate_sp.y = rate_sp.y.clamp(-rp_max, rp_max);
        rate_sp.z = rate_sp.z.clamp(-y_max, y_max);
        rate_sp
    }

    /// Rate PID to the torque [N m] asked of the mixer. Returns
    /// (torque, unsaturated angular acceleration, rate error).
    fn rate_control(
        &mut self,
        est: &EstimatedState,
        rate_sp: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let p = &self.params;
        let dt = self.dt_s;
        let w = est.body_rates_radps;
        if let Some(prev) = self.prev_rates {
            let raw = (w - prev) / dt;
            self.rates_dot += (raw - self.rates_dot) * low_pass_alpha(p.rate_d_cutoff_hz, dt);
        }
        self.prev_rates = Some(w);
        let err = rate_sp - w;
        let alpha = Vector3::from(p.rate_p).component_mul(&err) + self.rate_int
            - Vector3::from(p.rate_d).component_mul(&self.rates_dot);
        // Torque = J alpha + w x J w (thesis eq. (1.25) solved for the torque),
        // so the gains mean the same on every airframe.
        let jw = self.inertia.component_mul(&w);
        let torque = self.inertia.component_mul(&alpha) + w.cross(&jw);
        (torque, alpha, err)
    }

    fn rate_anti_windup(
        &mut self,
        asked: &(Vector3<f64>, Vector3<f64>, Vector3<f64>),
        achieved_torque: &Vector3<f64>,
        w: &Vector3<f64>,
    ) {
        let p = &self.params;
        let (_, alpha, err) = asked;
        // PX4's i-factor: large rate errors are transients (flips, tilt
        // reversals), not torque offsets; integrating them makes the
        // attitude bounce back past its set-point.
        let i_factor = err.map(|e| (1.0 - (e / RATE_I_ATTENUATION_RADPS).powi(2)).max(0.0));
        let mut d_int = Vector3::from(p.rate_i)
            .component_mul(err)
            .component_mul(&i_factor);
        if p.anti_windup {
            let jw = self.inertia.component_mul(w);
            let alpha_achieved = (achieved_torque - w.cross(&jw)).component_div(&self.inertia);
            d_int += (alpha_achieved - alpha) * p.rate_aw_gain_per_s;
        }
        self.rate_int += d_int * self.dt_s;
    }

    /// Quad-X mixer with desaturation: roll and pitch first, then the
    /// collective thrust is shifted to make room for them, and yaw gets
    /// what is left (yaw matters least for staying above the row).
    /// Returns the motor commands and the torque they really give.
    fn mix(&mut self, collective_n: f64, torque: &Vector3<f64>) -> ([f64; 4], Vector3<f64>) {
        let t_max = self.max_thrust_per_motor_n;
        let u_t = Vector4::repeat(collective_n / 4.0);
        let mut u_rp = self.allocation_inv * Vector4::new(0.0, torque.x, torque.y, 0.0);
        let u_y = self.allocation_inv * Vector4::new(0.0, 0.0, 0.0, torque.z);
        let mut saturated = false;

        let spread = u_rp.max() - u_rp.min();
        if spread > t_max {
            u_rp *= t_max / spread;
            saturated = true;
        }
        let mut m = u_t + u_rp;
        if m.max() > t_max {
            m.add_scalar_mut(t_max - m.max());
        }
        if m.min() < 0.0 {
            m.add_scalar_mut(-m.min());
        }
        let mut s: f64 = 1.0;
        for i in 0..4 {
            if u_y[i] > 0.0 {
                s = s.min((t_max - m[i]) / u_y[i]);
            } else if u_y[i] < 0.0 {
                s = s.min(m[i] / -u_y[i]);
            }
        }
        let s = s.clamp(0.0, 1.0);
        if s < 1.0 {
            saturated = true;
        }
        let m = (m + u_y * s).map(|t| t.clamp(0.0, t_max));
        let wrench = self.allocation * m;
        self.status.motors_saturated = saturated;
        (m.into(), Vector3::new(wrench[1], wrench[2], wrench[3]))
    }
}

/// Rate error at which the rate integrators stop integrating (PX4:
/// 400 deg/s).
const RATE_I_ATTENUATION_RADPS: f64 = 400.0 * std::f64::consts::PI / 180.0;

/// Coefficient of a discrete first-order low-pass filter.
fn low_pass_alpha(cutoff_hz: f64, dt: f64) -> f64 {
    let rc = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
    dt / (dt + rc)
}

/// Attitude whose body z points against the thrust force `thrust_ned` and
/// whose heading is `yaw_rad` (PX4's `bodyzToAttitude`).
pub fn attitude_from_thrust(thrust_ned: &Vector3<f64>, yaw_rad: f64) -> UnitQuaternion<f64> {
    let body_z = if thrust_ned.norm() > 1e-9 {
        -thrust_ned.normalize()
    } else {
        Vector3::z()
    };
    let y_c = Vector3::new(-yaw_rad.sin(), yaw_rad.cos(), 0.0);
    let mut body_x = y_c.cross(&body_z);
    // Thrust horizontal (never with the tilt limit): any heading will do.
    if body_x.norm() < 1e-9 {
        body_x = Vector3::new(yaw_rad.cos(), yaw_rad.sin(), 0.0);
    }
    let body_x = body_x.normalize();
    let body_y = body_z.cross(&body_x);
    let r = Matrix3::from_columns(&[body_x, body_y, body_z]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::tilt_of;

    fn controller() -> Controller {
        Controller::new(ControllerParams::default(), &Airframe::default_quad()).unwrap()
    }

    #[test]
    fn defaults_validate_and_round_trip_through_toml() {
        let p = ControllerParams::default();
        p.validate().unwrap();
        let text = toml::to_string(&p).unwrap();
        let back: ControllerParams = toml::from_str(&text).unwrap();
        assert_eq!(p, back);
        let partial: ControllerParams = toml::from_str("tilt_max_deg = 20.0").unwrap();
        assert_eq!(partial.tilt_max_deg, 20.0);
        assert_eq!(partial.xy_p, 0.95);
    }

    #[test]
    fn bad_params_are_named() {
        let p = ControllerParams {
            tilt_max_deg: 95.0,
            ..Default::default()
        };
        let e = Controller::new(p, &Airframe::default_quad()).unwrap_err();
        assert_eq!(e.field, "tilt_max_deg");
    }

    #[test]
    fn attitude_from_thrust_keeps_heading_and_axis() {
        let thrust = Vector3::new(3.0, -1.0, -14.0);
        let q = attitude_from_thrust(&thrust, 0.7);
        let bz = q * Vector3::z();
        assert!((bz + thrust.normalize()).norm() < 1e-12);
        // Heading of body x projected on the ground.
        let bx = q * Vector3::x();
        assert!((bx.y.atan2(bx.x) - 0.7).abs() < 0.1);
        let level = attitude_from_thrust(&Vector3::new(0.0, 0.0, -10.0), 0.7);
        assert!(tilt_of(&level) < 1e-12);
        assert!((level.euler_angles().2 - 0.7).abs() < 1e-12);
    }

    #[test]
    fn mixer_gives_the_torque_when_it_can() {
        let mut c = controller();
        let torque = Vector3::new(0.1, -0.2, 0.05);
        let (cmds, achieved) = c.mix(15.0, &torque);
        assert!((achieved - torque).norm() < 1e-12);
        assert!((cmds.iter().sum::<f64>() - 15.0).abs() < 1e-12);
        assert!(!c.status().motors_saturated);
        // Too much yaw: roll and pitch are kept, yaw is cut.
        let torque = Vector3::new(0.1, -0.2, 5.0);
        let (_, achieved) = c.mix(15.0, &torque);
        assert!((achieved.xy() - torque.xy()).norm() < 1e-12);
        assert!(achieved.z < torque.z && achieved.z > 0.0);
        assert!(c.status().motors_saturated);
    }

    #[test]
    fn tilt_setpoint_is_limited() {
        let mut c = controller();
        let af = Airframe::default_quad();
        let s = VehicleState::hovering(&af, Vector3::new(0.0, 0.0, -10.0), 0.0);
        c.update(
            &EstimatedState::from(&s),
            &Setpoint::position(Vector3::new(500.0, 300.0, -10.0)),
        );
        assert!(c.status().tilt_saturated);
        let tilt = tilt_of(&c.status().attitude_setpoint).to_degrees();
        assert!((tilt - 35.0).abs() < 1e-9, "tilt set-point {tilt}");
    }
}
