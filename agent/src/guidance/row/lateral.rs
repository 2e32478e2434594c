//! The lateral correction of the row line and the law that produces it
//! ([`super::Law`]): the PI of [`crate::guidance::compensator`], or the
//! Kalman filter of [`crate::guidance::drift`] predicted to the set-point's
//! time, saturated and rate limited.

use rowpilot_core::protocol::CompensatorState;

use crate::guidance::compensator::{Pi, PiConfig};
use crate::guidance::drift::{DriftConfig, OffsetFilter};
use crate::guidance::{GuidanceConfig, Law};

/// The lateral correction and what produces it, per [`Law`].
#[derive(Debug, Clone)]
pub(super) enum Lateral {
    Pi(Pi),
    Kalman {
        /// Started by the row's first accepted sighting.
        filter: Option<OffsetFilter>,
        limits: PiConfig,
        /// The correction in force, and the time it was set.
        out: f64,
        at: Option<f64>,
        saturated: bool,
        frozen: bool,
    },
}

impl Lateral {
    pub(super) fn new(cfg: &GuidanceConfig, initial_m: f64) -> Lateral {
        match cfg.law {
            Law::Pi => {
                let mut pi = Pi::new(cfg.pi);
                pi.reset_to(initial_m);
                Lateral::Pi(pi)
            }
            Law::Kalman => Lateral::Kalman {
                filter: None,
                limits: cfg.pi,
                out: clamp_finite(initial_m, cfg.pi.max_correction_m),
                at: None,
                saturated: false,
                frozen: false,
            },
        }
    }

    pub(super) fn output(&self) -> f64 {
        match self {
            Lateral::Pi(pi) => pi.output(),
            Lateral::Kalman { out, .. } => *out,
        }
    }

    /// The row acquired: the correction starts at the offset seen.
    pub(super) fn acquire(&mut self, drift: &DriftConfig, time_s: f64, offset_m: f64) {
        match self {
            Lateral::Pi(pi) => pi.reset_to(offset_m),
            Lateral::Kalman {
                filter,
                limits,
                out,
                at,
                ..
            } => {
                *filter = Some(OffsetFilter::new(*drift, time_s, offset_m));
                *out = clamp_finite(offset_m, limits.max_correction_m);
                *at = Some(time_s);
            }
        }
    }

    /// An accepted sighting of the offset, `dt_s` after the previous one
    /// (0 after a loss).
    pub(super) fn on_offset(&mut self, time_s: f64, offset_m: f64, dt_s: f64) {
        match self {
            Lateral::Pi(pi) => {
                let e = offset_m - pi.output();
                pi.update(e, dt_s);
            }
            Lateral::Kalman { filter, .. } => {
                if let Some(f) = filter {
                    f.update(time_s, offset_m);
                }
            }
        }
    }

    /// At a set-point (vehicle time `time_s`): the Kalman law's correction
    /// is the offset predicted to now, saturated and rate limited. The
    /// prediction runs at most `horizon_s` past the last sighting: past the
    /// line-lost time the correction is held, whether or not the loss is
    /// reported (the look from higher up keeps it from being).
    pub(super) fn at_setpoint(&mut self, time_s: f64, horizon_s: f64) {
        if let Lateral::Kalman {
            filter: Some(f),
            limits,
            out,
            at,
            saturated,
            frozen: false,
        } = self
        {
            if !time_s.is_finite() {
                return;
            }
            let target = f.predict_within(time_s, horizon_s);
            let sat = clamp_finite(target, limits.max_correction_m);
            let dt = at.map_or(0.0, |a| (time_s - a).max(0.0));
            let step = limits.max_rate_m_s * dt;
            let applied = sat.clamp(*out - step, *out + step);
            *saturated = (applied - target).abs() > 1e-9;
            *out = applied;
            *at = Some(time_s);
        }
    }

    /// The correction in force is still catching up with its target at
    /// the rate limit (the Kalman law; the PI has no separate target).
    pub(super) fn rate_limited(&self) -> bool {
        matches!(
            self,
            Lateral::Kalman {
                saturated: true,
                ..
            }
        )
    }

    pub(super) fn freeze(&mut self, on: bool) {
        match self {
            Lateral::Pi(pi) => pi.freeze(on),
            Lateral::Kalman { frozen, at, .. } => {
                *frozen = on;
                // The rate limit restarts when the line is found again.
                *at = None;
            }
        }
    }

    pub(super) fn state(&self) -> CompensatorState {
        match self {
            Lateral::Pi(pi) => pi.state(),
            // For the filter: the offset estimated at the last sighting
            // (`i_m`) and what the correction adds to it, the prediction to
            // the set-point's time and the limits (`p_m`).
            Lateral::Kalman {
                filter,
                out,
                saturated,
                frozen,
                ..
            } => {
                let m = filter.as_ref().map_or(*out, OffsetFilter::offset_m);
                CompensatorState {
                    p_m: *out - m,
                    i_m: m,
                    saturated: *saturated,
                    frozen: *frozen,
                }
            }
        }
    }
}

pub(super) fn clamp_finite(v: f64, max: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-max, max)
    } else {
        0.0
    }
}
