//! The PI compensator in the set-point path (thesis 3.3; anti-windup by back
//! calculation, thesis 4.4 and its Figure 4.3).
//!
//! It owns one scalar: the lateral correction `c`, metres, that is added to
//! the map's row line before the set-point goes to the autopilot. The
//! autopilot's position loop stays closed on GNSS; this loop only moves its
//! reference, so map error and slowly varying GNSS bias (which enter the
//! position loop at the same point, thesis 1.2 eq. 1.31) are absorbed by the
//! integral action.
//!
//! Per update, with `e` the error and `dt` the time between the frames the
//! errors were measured on (message time, never the wall clock):
//!
//! ```text
//! p      = kp * e
//! u      = p + i                                   (unsaturated)
//! c_sat  = clamp(u, -max_correction, +max_correction)
//! c_new  = clamp(c_sat, c - max_rate * dt, c + max_rate * dt)
//! i     += (ki * e + kaw * (c_new - u)) * dt       (back calculation)
//! c      = c_new
//! ```
//!
//! The back-calculation term uses the output actually applied (saturated
//! and rate-limited), so the integrator does not wind up while either limit
//! holds the output.

use rowpilot_core::protocol::CompensatorState;
use serde::{Deserialize, Serialize};

use super::GuidanceError;

/// Gains and limits of the compensator. The defaults are the tuning of
/// docs/guidance.md for a PX4-like position loop of bandwidth ~0.95 1/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PiConfig {
    /// Proportional gain, metres of correction per metre of error.
    pub kp: f64,
    /// Integral gain, 1/s.
    pub ki: f64,
    /// Back-calculation (anti-windup) gain, 1/s; 0 disables it.
    pub kaw: f64,
    /// Largest correction either way, metres.
    pub max_correction_m: f64,
    /// Largest rate of change of the correction, m/s.
    pub max_rate_m_s: f64,
}

impl Default for PiConfig {
    fn default() -> Self {
        Self {
            kp: 0.2,
            ki: 1.2,
            kaw: 1.0,
            max_correction_m: 12.0,
            max_rate_m_s: 2.0,
        }
    }
}

impl PiConfig {
    /// Check every field; the error names it as `guidance.<field>`.
    pub fn validate(&self) -> Result<(), GuidanceError> {
        let check = super::check_field;
        check(
            "kp",
            self.kp,
            (0.0..=10.0).contains(&self.kp),
            "between 0 and 10",
        )?;
        check(
            "ki",
            self.ki,
            self.ki > 0.0 && self.ki <= 10.0,
            "above 0 and at most 10 1/s",
        )?;
        check(
            "kaw",
            self.kaw,
            (0.0..=100.0).contains(&self.kaw),
            "between 0 and 100 1/s",
        )?;
        check(
            "max_correction_m",
            self.max_correction_m,
            self.max_correction_m > 0.0 && self.max_correction_m <= 100.0,
            "above 0 and at most 100 m",
        )?;
        check(
            "max_rate_m_s",
            self.max_rate_m_s,
            self.max_rate_m_s > 0.0 && self.max_rate_m_s <= 50.0,
            "above 0 and at most 50 m/s",
        )?;
        Ok(())
    }
}

/// The compensator's state: see the module docs for the law.
#[derive(Debug, Clone, PartialEq)]
pub struct Pi {
    cfg: PiConfig,
    p: f64,
    i: f64,
    out: f64,
    saturated: bool,
    frozen: bool,
}

impl Pi {
    /// A compensator at rest (zero correction). The configuration is used as
    /// given: validate it first ([`PiConfig::validate`]).
    pub fn new(cfg: PiConfig) -> Pi {
        Pi {
            cfg,
            p: 0.0,
            i: 0.0,
            out: 0.0,
            saturated: false,
            frozen: false,
        }
    }

    /// One step with the error `error_m` (set-point error the correction
    /// should drive to zero, same sign as the correction) measured `dt_s`
    /// after the previous one. Returns the correction, saturated and
    /// rate-limited. While frozen, or with `dt_s <= 0` or non-finite input,
    /// the output and the integrator are held.
    pub fn update(&mut self, error_m: f64, dt_s: f64) -> f64 {
        if self.frozen || !(error_m.is_finite() && dt_s.is_finite()) || dt_s <= 0.0 {
            return self.out;
        }
        let c = &self.cfg;
        let p = c.kp * error_m;
        let unsat = p + self.i;
        let sat = unsat.clamp(-c.max_correction_m, c.max_correction_m);
        let step = c.max_rate_m_s * dt_s;
        let applied = sat.clamp(self.out - step, self.out + step);
        // Back calculation (thesis 4.4): bleed the integrator by the amount the
        // limits took off the output, so it tracks what is applied.
        self.i += (c.ki * error_m + c.kaw * (applied - unsat)) * dt_s;
        self.p = p;
        self.saturated = (applied - unsat).abs() > 1e-12;
        self.out = applied;
        self.out
    }

    /// Line lost (`true`): hold the output and freeze the integrator until
    /// called with `false`.
    pub fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// The correction in force, metres.
    pub fn output(&self) -> f64 {
        self.out
    }

    pub fn state(&self) -> CompensatorState {
        CompensatorState {
            p_m: self.p,
            i_m: self.i,
            saturated: self.saturated,
            frozen: self.frozen,
        }
    }

    /// Bumpless start (a new row) from a carried-over correction: the
    /// integrator takes the whole of it (clamped to the saturation), the
    /// proportional part restarts from zero.
    pub fn reset_to(&mut self, output_m: f64) {
        let m = self.cfg.max_correction_m;
        let v = if output_m.is_finite() {
            output_m.clamp(-m, m)
        } else {
            0.0
        };
        self.out = v;
        self.i = v;
        self.p = 0.0;
        self.saturated = false;
        self.frozen = false;
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The compensator in RowGuidance's law (its input is the seen offset
    /// minus its output) with a first-order model of the autopilot's
    /// position loop, `x' = k (r - x)` (r = the correction, x the lateral
    /// position relative to the map row), and a camera that samples
    /// at `fps` and delivers each measurement `delay` later. `offset(t)` is
    /// the true row's lateral position. Returns (t, x, offset) every 5 ms.
    pub(crate) fn closed_loop(
        cfg: PiConfig,
        offset: impl Fn(f64) -> f64,
        t_end: f64,
        delay: f64,
        fps: f64,
    ) -> Vec<(f64, f64, f64)> {
        let (k, h) = (0.95, 0.005);
        let mut pi = Pi::new(cfg);
        let (mut x, mut t) = (0.0, 0.0);
        let mut next_frame = 0.0;
        let mut queue: std::collections::VecDeque<(f64, f64, f64)> = Default::default();
        let mut last_frame: Option<f64> = None;
        let mut out = Vec::new();
        while t < t_end {
            if t >= next_frame - 1e-9 {
                // Vision measures the true row's offset from the map row.
                queue.push_back((t + delay, t, offset(t)));
                next_frame += 1.0 / fps;
            }
            while queue.front().is_some_and(|f| f.0 <= t + 1e-9) {
                let (_, tf, o) = queue.pop_front().unwrap();
                let dt = last_frame.map_or(0.0, |l| tf - l);
                // RowGuidance's law: drive the correction to the offset seen.
                pi.update(o - pi.output(), dt);
                last_frame = Some(tf);
            }
            x += k * (pi.output() - x) * h;
            t += h;
            out.push((t, x, offset(t)));
        }
        out
    }

    #[test]
    fn step_response_converges_without_overshoot() {
        let o = 3.0;
        let run = closed_loop(PiConfig::default(), |_| o, 40.0, 0.1, 15.0);
        let peak = run.iter().map(|r| r.1).fold(f64::MIN, f64::max);
        let overshoot = (peak - o) / o * 100.0;
        let settle = run
            .iter()
            .filter(|r| (r.1 - o).abs() > 0.02 * o)
            .map(|r| r.0)
            .fold(0.0, f64::max);
        let rise = run.iter().find(|r| r.1 > 0.9 * o).unwrap().0;
        let end = run.last().unwrap().1;
        eprintln!(
            "step 3 m: overshoot {overshoot:.2} %, 90 % rise {rise:.2} s, 2 % settling {settle:.2} s"
        );
        assert!((end - o).abs() < 1e-3, "final {end}");
        assert!(overshoot < 1.0, "overshoot {overshoot:.2} %");
        assert!(settle < 9.0, "2 % settling {settle:.2} s");
        assert!(rise < 6.0, "90 % rise {rise:.2} s");
        // With four times the camera delay the loop stays well damped.
        let slow = closed_loop(PiConfig::default(), |_| o, 40.0, 0.4, 15.0);
        let peak = slow.iter().map(|r| r.1).fold(f64::MIN, f64::max);
        eprintln!(
            "step 3 m, 0.4 s delay: overshoot {:.2} %",
            (peak - o) / o * 100.0
        );
        assert!((peak - o) / o < 0.02, "overshoot with 0.4 s delay {peak}");
    }

    /// Saturation at 2 m against a 3 m offset for 20 s, then the offset
    /// drops to 1.5 m, within the saturation. Returns (largest excursion
    /// from 1.5 m from 6 s after the drop on, time to come within 5 cm).
    fn windup_case(kaw: f64) -> (f64, f64) {
        let cfg = PiConfig {
            kaw,
            max_correction_m: 2.0,
            ..PiConfig::default()
        };
        let run = closed_loop(cfg, |t| if t < 20.0 { 3.0 } else { 1.5 }, 80.0, 0.1, 15.0);
        let excursion = run
            .iter()
            .filter(|r| r.0 > 26.0)
            .map(|r| (r.1 - 1.5).abs())
            .fold(0.0, f64::max);
        let settle = run
            .iter()
            .filter(|r| r.0 > 20.0 && (r.1 - 1.5).abs() > 0.05)
            .map(|r| r.0 - 20.0)
            .fold(0.0, f64::max);
        (excursion, settle)
    }

    #[test]
    fn back_calculation_prevents_windup() {
        let (with, settle_with) = windup_case(PiConfig::default().kaw);
        let (without, settle_without) = windup_case(0.0);
        let msg = format!(
            "excursion from 6 s after the drop: {with:.3} m with back calculation, \
             {without:.3} m without; within 5 cm after {settle_with:.1} s vs {settle_without:.1} s"
        );
        eprintln!("{msg}");
        assert!(with < 0.05, "{msg}");
        assert!(without > 0.45, "{msg}");
        assert!(with < 0.2 * without, "{msg}");
        assert!(settle_with < 8.0 && settle_without > 25.0, "{msg}");
    }

    #[test]
    fn rate_limit_is_respected() {
        let cfg = PiConfig {
            kp: 5.0,
            ki: 5.0,
            max_rate_m_s: 0.5,
            ..PiConfig::default()
        };
        let mut pi = Pi::new(cfg);
        let mut prev = 0.0;
        let dt = 1.0 / 15.0;
        for _ in 0..60 {
            let c = pi.update(10.0, dt);
            assert!((c - prev).abs() <= 0.5 * dt + 1e-12, "step {}", c - prev);
            prev = c;
        }
        assert!(pi.state().saturated);
        assert!(pi.output() <= cfg.max_correction_m);
        // The integrator does not run away while the rate limit holds.
        assert!(
            pi.state().i_m < 2.0 * cfg.max_correction_m,
            "{:?}",
            pi.state()
        );
    }

    #[test]
    fn freeze_holds_output_and_integrator() {
        let mut pi = Pi::new(PiConfig::default());
        for _ in 0..30 {
            pi.update(1.0, 0.1);
        }
        let (out, st) = (pi.output(), pi.state());
        pi.freeze(true);
        for _ in 0..30 {
            assert_eq!(pi.update(-4.0, 0.1), out);
        }
        assert_eq!(pi.state().i_m, st.i_m);
        assert!(pi.state().frozen);
        pi.freeze(false);
        assert!(pi.update(-4.0, 0.1) < out);
    }

    #[test]
    fn reset_is_bumpless() {
        let mut pi = Pi::new(PiConfig::default());
        pi.reset_to(2.5);
        assert_eq!(pi.output(), 2.5);
        // Zero error: the output stays where it was put.
        assert!((pi.update(0.0, 0.1) - 2.5).abs() < 1e-12);
        pi.reset_to(100.0);
        assert_eq!(pi.output(), PiConfig::default().max_correction_m);
    }

    #[test]
    fn bad_gains_are_named() {
        let bad = [
            (
                PiConfig {
                    kp: -1.0,
                    ..Default::default()
                },
                "guidance.kp",
            ),
            (
                PiConfig {
                    ki: 0.0,
                    ..Default::default()
                },
                "guidance.ki",
            ),
            (
                PiConfig {
                    kaw: f64::NAN,
                    ..Default::default()
                },
                "guidance.kaw",
            ),
            (
                PiConfig {
                    max_correction_m: 0.0,
                    ..Default::default()
                },
                "guidance.max_correction_m",
            ),
            (
                PiConfig {
                    max_rate_m_s: -2.0,
                    ..Default::default()
                },
                "guidance.max_rate_m_s",
            ),
        ];
        for (cfg, field) in bad {
            let msg = cfg.validate().unwrap_err().to_string();
            assert!(msg.contains(field), "{msg}");
        }
        PiConfig::default().validate().unwrap();
    }
}
