//! Rigid-body flight dynamics of the simulated quadrotor (thesis chapter 1,
//! section 1.1).
//!
//! It owns the airframe's physical parameters ([`Airframe`], read from
//! `sim/config/quad.toml`), the true state of the vehicle ([`VehicleState`])
//! and its integration in time ([`Vehicle::step`]): Newton-Euler equations
//! with gravity, linear and angular aerodynamic drag against the relative
//! airspeed (so wind acts through drag), first-order motor lag, quad-X motor
//! geometry and a flat ground at z = 0. It knows nothing about control: it
//! takes motor thrust commands and returns where the vehicle went.
//!
//! Frames follow docs/design.md: positions and velocities in local NED (z down,
//! altitude = -z), body frame x forward, y right, z down, attitude as the
//! unit quaternion that rotates body vectors into NED, all SI, radians.

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Standard gravity [m/s^2]; gravity is `+GRAVITY_MPS2` along NED z.
pub const GRAVITY_MPS2: f64 = 9.80665;

/// The default airframe file, kept in the crate so `default_quad` and the
/// file can be checked against each other.
pub const DEFAULT_QUAD_TOML: &str = include_str!("../config/quad.toml");

/// Physical parameters of a quad-X multirotor.
///
/// Motors are numbered as in PX4's `quad_x` geometry: 0 front-right,
/// 1 rear-left (both spinning counter-clockwise seen from above), 2
/// front-left, 3 rear-right (both clockwise).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Airframe {
    /// Take-off mass [kg].
    pub mass_kg: f64,
    /// Principal moments of inertia [Ixx, Iyy, Izz] about body x, y, z
    /// [kg m^2]; products of inertia are neglected (symmetric frame, thesis
    /// eq. (1.24) with Jxy = Jxz = Jyz = 0).
    pub inertia_kg_m2: [f64; 3],
    /// Distance from the centre of mass to each motor axis [m]; arms at 45
    /// degrees from body x.
    pub arm_length_m: f64,
    /// Largest thrust one motor can produce [N]; commands are clamped to
    /// [0, this].
    pub max_thrust_per_motor_n: f64,
    /// Propeller reaction torque about the motor axis per newton of thrust
    /// [N m / N].
    pub yaw_torque_per_thrust_m: f64,
    /// Time constant of the first-order lag of thrust behind command [s].
    pub motor_time_constant_s: f64,
    /// Linear drag along body x, y, z per m/s of airspeed [N / (m/s)], thesis
    /// eq. (1.27).
    pub linear_drag_n_per_mps: [f64; 3],
    /// Angular damping about body x, y, z per rad/s [N m / (rad/s)], thesis
    /// eq. (1.28).
    pub angular_drag_nm_per_radps: [f64; 3],
}

/// Why an airframe description was refused.
#[derive(Debug, thiserror::Error)]
pub enum AirframeError {
    /// Not valid TOML, a missing or unknown field, or a wrong type; toml's
    /// message names the field.
    #[error("airframe TOML: {0}")]
    Parse(#[from] toml::de::Error),
    /// A field parsed but is physically impossible (the field as spelled
    /// in the TOML file; for arrays, the first bad component).
    #[error("airframe: {0}")]
    OutOfRange(#[from] rowpilot_core::OutOfRange),
}

impl Airframe {
    /// The default 1.5 kg quad; equal to `sim/config/quad.toml`.
    pub fn default_quad() -> Self {
        Airframe {
            mass_kg: 1.5,
            inertia_kg_m2: [0.029, 0.029, 0.055],
            arm_length_m: 0.25,
            max_thrust_per_motor_n: 8.0,
            yaw_torque_per_thrust_m: 0.016,
            motor_time_constant_s: 0.03,
            linear_drag_n_per_mps: [0.25, 0.25, 0.35],
            angular_drag_nm_per_radps: [0.003, 0.003, 0.005],
        }
    }

    /// Parses and validates an airframe description.
    pub fn from_toml_str(text: &str) -> Result<Self, AirframeError> {
        let airframe: Airframe = toml::from_str(text)?;
        airframe.validate()?;
        Ok(airframe)
    }

    /// Checks that the parameters describe a vehicle that can exist and fly.
    pub fn validate(&self) -> Result<(), AirframeError> {
        fn bad(field: &'static str, value: f64, reason: &'static str) -> AirframeError {
            AirframeError::OutOfRange(rowpilot_core::OutOfRange::new(field, reason, value))
        }
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, v, "finite and > 0"))
            }
        };
        let non_negative = |field: &'static str, vs: &[f64]| match vs
            .iter()
            .find(|v| !(v.is_finite() && **v >= 0.0))
        {
            Some(v) => Err(bad(field, *v, "finite and >= 0")),
            None => Ok(()),
        };
        positive("mass_kg", self.mass_kg)?;
        for &i in &self.inertia_kg_m2 {
            positive("inertia_kg_m2", i)?;
        }
        // Principal moments of a real body obey the triangle inequality;
        // violating it means a typo (e.g. a missing decimal place).
        let [ixx, iyy, izz] = self.inertia_kg_m2;
        if ixx + iyy < izz || ixx + izz < iyy || iyy + izz < ixx {
            return Err(bad(
                "inertia_kg_m2",
                izz,
                "principal moments satisfying the triangle inequality",
            ));
        }
        positive("arm_length_m", self.arm_length_m)?;
        positive("max_thrust_per_motor_n", self.max_thrust_per_motor_n)?;
        if 4.0 * self.max_thrust_per_motor_n <= self.mass_kg * GRAVITY_MPS2 {
            return Err(bad(
                "max_thrust_per_motor_n",
                self.max_thrust_per_motor_n,
                "enough for four motors to lift more than the weight",
            ));
        }
        // Zero would make yaw uncontrollable and the mixer singular.
        positive("yaw_torque_per_thrust_m", self.yaw_torque_per_thrust_m)?;
        positive("motor_time_constant_s", self.motor_time_constant_s)?;
        non_negative("linear_drag_n_per_mps", &self.linear_drag_n_per_mps)?;
        non_negative("angular_drag_nm_per_radps", &self.angular_drag_nm_per_radps)?;
        Ok(())
    }

    /// Weight [N].
    pub fn weight_n(&self) -> f64 {
        self.mass_kg * GRAVITY_MPS2
    }

    /// Diagonal inertia as a vector [kg m^2].
    pub fn inertia(&self) -> Vector3<f64> {
        Vector3::from(self.inertia_kg_m2)
    }

    /// Motor positions in the body frame [m] (x forward, y right), in motor
    /// order (see [`Airframe`]).
    pub fn motor_positions_body_m(&self) -> [Vector3<f64>; 4] {
        let a = self.arm_length_m * std::f64::consts::FRAC_1_SQRT_2;
        [
            Vector3::new(a, a, 0.0),
            Vector3::new(-a, -a, 0.0),
            Vector3::new(a, -a, 0.0),
            Vector3::new(-a, a, 0.0),
        ]
    }

    /// The quad-X geometry: maps the four motor thrusts [N] to
    /// [total thrust N, roll torque, pitch torque, yaw torque N m] in body
    /// axes.
    ///
    /// A motor at r pushing along -z gives r x (0, 0, -T) = (-y T, x T, 0);
    /// a counter-clockwise propeller (seen from above) twists the body
    /// clockwise, which is positive yaw about body z (down).
    pub fn allocation_matrix(&self) -> Matrix4<f64> {
        let k = self.yaw_torque_per_thrust_m;
        let spin = [1.0, 1.0, -1.0, -1.0];
        let mut m = Matrix4::zeros();
        for (i, r) in self.motor_positions_body_m().iter().enumerate() {
            m[(0, i)] = 1.0;
            m[(1, i)] = -r.y;
            m[(2, i)] = r.x;
            m[(3, i)] = spin[i] * k;
        }
        m
    }
}

/// The true state of the vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleState {
    /// Position in local NED [m]; altitude above ground is `-z`.
    pub position_ned_m: Vector3<f64>,
    /// Velocity over ground in NED [m/s].
    pub velocity_ned_mps: Vector3<f64>,
    /// Rotation body -> NED.
    pub attitude: UnitQuaternion<f64>,
    /// Angular velocity of the body relative to NED, in body axes [rad/s].
    pub body_rates_radps: Vector3<f64>,
    /// Thrust each motor is producing now [N], in motor order.
    pub motor_thrusts_n: [f64; 4],
    /// True while the vehicle rests on the ground (thrust below weight).
    pub on_ground: bool,
}

impl VehicleState {
    /// Resting on the ground at `north_m, east_m`, motors stopped, heading
    /// `yaw_rad` from North, clockwise.
    pub fn on_ground(north_m: f64, east_m: f64, yaw_rad: f64) -> Self {
        VehicleState {
            position_ned_m: Vector3::new(north_m, east_m, 0.0),
            velocity_ned_mps: Vector3::zeros(),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            body_rates_radps: Vector3::zeros(),
            motor_thrusts_n: [0.0; 4],
            on_ground: true,
        }
    }

    /// Level and still at `position_ned_m`, each motor giving a quarter of
    /// the weight (a trimmed hover).
    pub fn hovering(airframe: &Airframe, position_ned_m: Vector3<f64>, yaw_rad: f64) -> Self {
        VehicleState {
            position_ned_m,
            velocity_ned_mps: Vector3::zeros(),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            body_rates_radps: Vector3::zeros(),
            motor_thrusts_n: [airframe.weight_n() / 4.0; 4],
            on_ground: false,
        }
    }

    /// Angle between body z and NED z [rad]: how far the camera's optical
    /// axis leans from the vertical.
    pub fn tilt_rad(&self) -> f64 {
        tilt_of(&self.attitude)
    }

    /// Heading [rad] from North, clockwise, in (-pi, pi].
    pub fn yaw_rad(&self) -> f64 {
        self.attitude.euler_angles().2
    }

    /// Sum of the motor thrusts [N].
    pub fn total_thrust_n(&self) -> f64 {
        self.motor_thrusts_n.iter().sum()
    }
}

/// Angle between body z and NED z of an attitude [rad].
pub fn tilt_of(attitude: &UnitQuaternion<f64>) -> f64 {
    let z_body = attitude * Vector3::z();
    z_body.z.clamp(-1.0, 1.0).acos()
}

/// The simulated vehicle: airframe, true state and simulation time.
#[derive(Debug, Clone)]
pub struct Vehicle {
    airframe: Airframe,
    allocation: Matrix4<f64>,
    state: VehicleState,
    time_s: f64,
    max_step_s: f64,
}

/// Default integration step [s]; fine against the 0.03 s motor lag and
/// the rate loop's bandwidth, cheap enough for tests.
pub const DEFAULT_MAX_STEP_S: f64 = 1.0 / 1000.0;

/// The continuous state as RK4 sees it: the quaternion is left free and
/// renormalised after each step.
#[derive(Debug, Clone, Copy)]
struct Raw {
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: Quaternion<f64>,
    w: Vector3<f64>,
    t: Vector4<f64>,
}

impl Raw {
    fn add(&self, d: &Raw, h: f64) -> Raw {
        Raw {
            p: self.p + d.p * h,
            v: self.v + d.v * h,
            q: self.q + d.q * h,
            w: self.w + d.w * h,
            t: self.t + d.t * h,
        }
    }
}

impl Vehicle {
    /// A vehicle of `airframe` starting in `state`, at time 0.
    pub fn new(airframe: Airframe, state: VehicleState) -> Self {
        let allocation = airframe.allocation_matrix();
        Vehicle {
            airframe,
            allocation,
            state,
            time_s: 0.0,
            max_step_s: DEFAULT_MAX_STEP_S,
        }
    }

    /// Sets the largest RK4 step [s]; `step` splits longer intervals.
    pub fn with_max_step(mut self, max_step_s: f64) -> Self {
        assert!(max_step_s > 0.0, "max_step_s must be > 0");
        self.max_step_s = max_step_s;
        self
    }

    /// The true state.
    pub fn state(&self) -> &VehicleState {
        &self.state
    }

    /// The airframe this vehicle flies with.
    pub fn airframe(&self) -> &Airframe {
        &self.airframe
    }

    /// Simulation time [s].
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Advances the vehicle by `dt_s` seconds holding the motor thrust
    /// commands `motor_cmds_n` [N] (clamped to [0, max thrust]) in a wind of
    /// `wind_ned_mps` (the velocity of the air over ground).
    pub fn step(&mut self, dt_s: f64, motor_cmds_n: [f64; 4], wind_ned_mps: Vector3<f64>) {
        if dt_s <= 0.0 {
            return;
        }
        let t_max = self.airframe.max_thrust_per_motor_n;
        let cmds = Vector4::from(motor_cmds_n).map(|c| {
            if c.is_finite() {
                c.clamp(0.0, t_max)
            } else {
                0.0
            }
        });
        let n = (dt_s / self.max_step_s).ceil().max(1.0) as usize;
        let h = dt_s / n as f64;
        for _ in 0..n {
            self.rk4(h, &cmds, &wind_ned_mps);
            self.ground_contact();
        }
        self.time_s += dt_s;
    }

    fn rk4(&mut self, h: f64, cmds: &Vector4<f64>, wind: &Vector3<f64>) {
        let s = &self.state;
        let x = Raw {
            p: s.position_ned_m,
            v: s.velocity_ned_mps,
            q: *s.attitude.quaternion(),
            w: s.body_rates_radps,
            t: Vector4::from(s.motor_thrusts_n),
        };
        let k1 = self.derivative(&x, cmds, wind);
        let k2 = self.derivative(&x.add(&k1, h / 2.0), cmds, wind);
        let k3 = self.derivative(&x.add(&k2, h / 2.0), cmds, wind);
        let k4 = self.derivative(&x.add(&k3, h), cmds, wind);
        let sum = Raw {
            p: k1.p + (k2.p + k3.p) * 2.0 + k4.p,
            v: k1.v + (k2.v + k3.v) * 2.0 + k4.v,
            q: k1.q + (k2.q + k3.q) * 2.0 + k4.q,
            w: k1.w + (k2.w + k3.w) * 2.0 + k4.w,
            t: k1.t + (k2.t + k3.t) * 2.0 + k4.t,
        };
        let y = x.add(&sum, h / 6.0);
        let s = &mut self.state;
        s.position_ned_m = y.p;
        s.velocity_ned_mps = y.v;
        // RK4 does not preserve |q| = 1 (thesis eq. (1.13)): project back.
        s.attitude = UnitQuaternion::from_quaternion(y.q);
        s.body_rates_radps = y.w;
        s.motor_thrusts_n = y.t.map(|t| t.max(0.0)).into();
    }

    /// Time derivative of the state.
    fn derivative(&self, x: &Raw, cmds: &Vector4<f64>, wind: &Vector3<f64>) -> Raw {
        let af = &self.airframe;
        let r = UnitQuaternion::from_quaternion(x.q);
        let thrusts = x.t.map(|t| t.max(0.0));
        let wrench = self.allocation * thrusts;

        // Translational motion in NED, where the inertial form of thesis eq.
        // (1.22) has no omega x v term: m dv/dt = R f_B + m g e3 (1.26),
        // with the drag of (1.27) acting on the airspeed, so wind pushes the
        // vehicle through drag.
        let airspeed_body = r.inverse() * (x.v - wind);
        let drag_body = -Vector3::from(af.linear_drag_n_per_mps).component_mul(&airspeed_body);
        let thrust_body = Vector3::new(0.0, 0.0, -wrench[0]);
        let dv = r * (thrust_body + drag_body) / af.mass_kg + Vector3::new(0.0, 0.0, GRAVITY_MPS2);

        // Rotational motion, thesis eq. (1.25) with the torques of (1.28) and
        // (1.30): J dw/dt = tau_c + tau_d - w x J w.
        let j = af.inertia();
        let tau_c = Vector3::new(wrench[1], wrench[2], wrench[3]);
        let tau_d = -Vector3::from(af.angular_drag_nm_per_radps).component_mul(&x.w);
        let dw = (tau_c + tau_d - x.w.cross(&j.component_mul(&x.w))).component_div(&j);

        // Attitude kinematics: dq/dt = 1/2 q (x) (w, 0), the Hamilton product
        // of thesis eq. (1.17) with the body rates as a pure quaternion.
        let dq = x.q * Quaternion::from_imag(x.w) * 0.5;

        // Motor lag: dT/dt = (T_cmd - T) / tau.
        let dt = (cmds - x.t) / af.motor_time_constant_s;

        Raw {
            p: x.v,
            v: dv,
            q: dq,
            w: dw,
            t: dt,
        }
    }

    /// The ground at z = 0 is rigid: the vehicle cannot sink into it, and
    /// while its thrust cannot lift it, it rests level (keeping its heading)
    /// instead of sliding or spinning on its legs.
    fn ground_contact(&mut self) {
        let weight = self.airframe.weight_n();
        let s = &mut self.state;
        if s.position_ned_m.z < 0.0 {
            s.on_ground = false;
            return;
        }
        s.position_ned_m.z = 0.0;
        if s.velocity_ned_mps.z > 0.0 {
            s.velocity_ned_mps.z = 0.0;
        }
        let body_z = s.attitude * Vector3::z();
        let upward_thrust = s.total_thrust_n() * body_z.z;
        let resting = upward_thrust <= weight;
        s.on_ground = resting;
        if resting {
            s.velocity_ned_mps = Vector3::zeros();
            s.body_rates_radps = Vector3::zeros();
            let yaw = s.attitude.euler_angles().2;
            s.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_quad_is_valid() {
        Airframe::default_quad().validate().unwrap();
    }

    #[test]
    fn allocation_signs() {
        let af = Airframe::default_quad();
        let m = af.allocation_matrix();
        // More thrust on the right motors (0 front-right, 3 rear-right)
        // rolls left: negative roll torque.
        let w = m * Vector4::new(1.0, 0.0, 0.0, 1.0);
        assert!(w[1] < 0.0 && w[2].abs() < 1e-12);
        // Front motors (0, 2) pitch the nose up: positive pitch torque.
        let w = m * Vector4::new(1.0, 0.0, 1.0, 0.0);
        assert!(w[2] > 0.0 && w[1].abs() < 1e-12);
        assert!(m.try_inverse().is_some());
    }

    #[test]
    fn free_fall_matches_g() {
        let af = Airframe {
            linear_drag_n_per_mps: [0.0; 3],
            ..Airframe::default_quad()
        };
        let start = Vector3::new(0.0, 0.0, -100.0);
        let mut state = VehicleState::hovering(&af, start, 0.0);
        state.motor_thrusts_n = [0.0; 4];
        let mut v = Vehicle::new(af, state);
        for _ in 0..100 {
            v.step(0.01, [0.0; 4], Vector3::zeros());
        }
        let z = v.state().position_ned_m.z;
        let expected = -100.0 + 0.5 * GRAVITY_MPS2;
        assert!((z - expected).abs() < 1e-9, "z = {z}, expected {expected}");
    }

    #[test]
    fn trimmed_hover_stays_put_and_ground_stops_descent() {
        let af = Airframe::default_quad();
        let hover = af.weight_n() / 4.0;
        let start = Vector3::new(0.0, 0.0, -2.0);
        let mut v = Vehicle::new(af.clone(), VehicleState::hovering(&af, start, 0.3));
        for _ in 0..1000 {
            v.step(0.01, [hover; 4], Vector3::zeros());
        }
        assert!((v.state().position_ned_m - start).norm() < 1e-9);
        assert!((v.state().attitude.norm() - 1.0).abs() < 1e-12);
        for _ in 0..300 {
            v.step(0.01, [0.5 * hover; 4], Vector3::zeros());
        }
        let s = v.state();
        assert!(s.on_ground);
        assert_eq!(s.position_ned_m.z, 0.0);
        assert_eq!(s.velocity_ned_mps.z, 0.0);
        assert!((s.yaw_rad() - 0.3).abs() < 1e-9);
    }

    #[test]
    fn wind_drags_a_level_vehicle_downwind() {
        let af = Airframe::default_quad();
        let hover = af.weight_n() / 4.0;
        let start = Vector3::new(0.0, 0.0, -10.0);
        let mut v = Vehicle::new(af.clone(), VehicleState::hovering(&af, start, 0.0));
        for _ in 0..1000 {
            v.step(0.01, [hover; 4], Vector3::new(0.0, 5.0, 0.0));
        }
        // Level, the drag is the only horizontal force: the vehicle
        // approaches the wind speed as 5 (1 - exp(-k t / m)).
        let vel = v.state().velocity_ned_mps;
        let expected = 5.0 * (1.0 - (-af.linear_drag_n_per_mps[1] * 10.0 / af.mass_kg).exp());
        assert!((vel.y - expected).abs() < 1e-6, "{vel} vs {expected}");
        assert!(vel.x.abs() < 1e-12 && vel.z.abs() < 1e-9);
    }

    #[test]
    fn yaw_torque_spins_clockwise_seen_from_above() {
        let af = Airframe::default_quad();
        let hover = af.weight_n() / 4.0;
        let state = VehicleState::hovering(&af, Vector3::new(0.0, 0.0, -10.0), 0.0);
        let mut v = Vehicle::new(af, state);
        // Counter-clockwise motors 0 and 1 faster: body turns clockwise.
        v.step(
            0.2,
            [hover + 0.5, hover + 0.5, hover - 0.5, hover - 0.5],
            Vector3::zeros(),
        );
        assert!(v.state().body_rates_radps.z > 0.0);
        assert!(v.state().yaw_rad() > 0.0);
    }
}
