use super::*;
use crate::guidance::{DriftConfig, Law, PiConfig};

const K: f64 = 0.95;

/// A sighting of the line through `a` with direction `psi` from a
/// vehicle truly at `v`.
fn sighting(v: [f64; 2], a: [f64; 2], psi: f64) -> RowSighting {
    let u = [psi.cos(), psi.sin()];
    let s = (v[0] - a[0]) * u[0] + (v[1] - a[1]) * u[1];
    let nearest = [a[0] + s * u[0] - v[0], a[1] + s * u[1] - v[1]];
    RowSighting {
        right_m: -nearest[0] * u[1] + nearest[1] * u[0],
        direction_rad: psi,
        nearest_ne: nearest,
    }
}

struct Xorshift(u64);
impl Xorshift {
    fn noise(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

struct Trace {
    /// (time, true cross-track to the true row, along, finished)
    samples: Vec<(f64, f64, f64, bool)>,
    carrot_ahead: bool,
    finished_at: Option<f64>,
    rejected: usize,
    final_correction: f64,
}

/// Map row from (0, 0), heading 30 degrees, `length` m; the true row 3 m
/// to its right; GNSS bias 1 m (estimate = truth + bias). A first-order
/// position loop (x' = K (r - x) on the estimate), a 15 fps camera with
/// 0.1 s latency and +-5 cm uniform noise, set-points at 20 Hz.
fn fly(cfg: &GuidanceConfig, length: f64, bias: [f64; 2]) -> Trace {
    fly_from(cfg, length, bias, 10.0)
}

/// [`fly`] with a run-in of `run_in` metres.
fn fly_from(cfg: &GuidanceConfig, length: f64, bias: [f64; 2], run_in: f64) -> Trace {
    fly_case(cfg, length, bias, run_in, f64::NEG_INFINITY)
}

/// What the camera sees ahead of the vehicle, metres.
const VIEW_AHEAD_M: f64 = 4.0;

/// [`fly_from`] with the true row starting `row_start` metres along the
/// map row: no sighting before the camera sees that far.
fn fly_case(
    cfg: &GuidanceConfig,
    length: f64,
    bias: [f64; 2],
    run_in: f64,
    row_start: f64,
) -> Trace {
    let view = View {
        row_start,
        across: f64::INFINITY,
        edge: 0.0,
    };
    fly_seen(cfg, length, bias, run_in, view)
}

/// What the camera of [`fly_seen`] sees.
#[derive(Clone, Copy)]
struct View {
    /// The true row starts this far along the map row: no sighting
    /// before the camera sees that far ([`VIEW_AHEAD_M`]).
    row_start: f64,
    /// A row is seen within this distance either side of the vehicle ...
    across: f64,
    /// ... and, half cut by the image's edge, this much further at
    /// [`EDGE_CONFIDENCE`].
    edge: f64,
}

/// The detector's confidence in a row cut by the image's edge.
const EDGE_CONFIDENCE: f64 = 0.35;

/// [`fly_case`] with a camera that sees what `view` says.
fn fly_seen(cfg: &GuidanceConfig, length: f64, bias: [f64; 2], run_in: f64, view: View) -> Trace {
    let View {
        row_start,
        across: view_across,
        edge,
    } = view;
    let psi = 30f64.to_radians();
    let (u, r) = ([psi.cos(), psi.sin()], [-psi.sin(), psi.cos()]);
    let exit = [u[0] * length, u[1] * length];
    let true_a = [3.0 * r[0], 3.0 * r[1]];
    let (run_out, speed) = (10.0, 3.0);
    let mut g = RowGuidance::new(cfg, [0.0, 0.0], exit, -16.0, speed, run_in, run_out, 0.0);
    let mut est = [-run_in * u[0], -run_in * u[1]];
    let mut sp = est;
    let (h, mut t) = (0.005, 0.0);
    let (mut next_frame, mut next_sp) = (0.0, 0.0);
    let mut queue: Vec<(f64, f64, [f64; 2], RowSighting, f64)> = Vec::new();
    let mut rng = Xorshift(0x2545f4914f6cdd1d);
    let mut trace = Trace {
        samples: Vec::new(),
        carrot_ahead: true,
        finished_at: None,
        rejected: 0,
        final_correction: 0.0,
    };
    while t < 200.0 && trace.finished_at.is_none() {
        let truth = [est[0] - bias[0], est[1] - bias[1]];
        let across = (truth[0] - true_a[0]) * r[0] + (truth[1] - true_a[1]) * r[1];
        let in_view = truth[0] * u[0] + truth[1] * u[1] + VIEW_AHEAD_M >= row_start
            && across.abs() <= view_across + edge;
        let confidence = if across.abs() <= view_across {
            0.9
        } else {
            EDGE_CONFIDENCE
        };
        if t >= next_frame - 1e-9 && in_view {
            let mut s = sighting(truth, true_a, psi);
            let n = 0.05 * rng.noise();
            s.nearest_ne = [s.nearest_ne[0] + n * r[0], s.nearest_ne[1] + n * r[1]];
            s.right_m += n;
            queue.push((t + 0.1, t, est, s, confidence));
            next_frame += 1.0 / 15.0;
        }
        while !queue.is_empty() && queue[0].0 <= t + 1e-9 {
            let (_, tf, e, s, confidence) = queue.remove(0);
            if g.on_sighting(tf, e, &s, confidence) != SightingUse::Accepted {
                trace.rejected += 1;
            }
        }
        if t >= next_sp - 1e-9 {
            let out = g.setpoint(t, est);
            sp = out.ne;
            if out.carrot_along_m <= out.along_m
                && out.carrot_along_m < length + run_out
                && !out.waiting_at_entry
            {
                trace.carrot_ahead = false;
            }
            if out.finished {
                trace.finished_at = Some(t);
            }
            let xt = (truth[0] - true_a[0]) * r[0] + (truth[1] - true_a[1]) * r[1];
            trace.samples.push((t, xt, out.along_m, out.finished));
            next_sp += 0.05;
        }
        est = [
            est[0] + K * (sp[0] - est[0]) * h,
            est[1] + K * (sp[1] - est[1]) * h,
        ];
        t += h;
    }
    trace.final_correction = g.correction_m();
    trace
}

#[test]
fn closed_loop_settles_on_the_true_row() {
    let bias = [0.0, 1.0];
    let trace = fly(&GuidanceConfig::default(), 150.0, bias);
    let settle = 12.0;
    let worst_after = trace
        .samples
        .iter()
        .filter(|s| s.0 > settle)
        .map(|s| s.1.abs())
        .fold(0.0, f64::max);
    let time_in_10cm = trace
        .samples
        .iter()
        .filter(|s| s.1.abs() > 0.1)
        .map(|s| s.0)
        .fold(0.0, f64::max);
    eprintln!(
        "row: |true cross-track| after {settle} s <= {worst_after:.3} m, within 10 cm from \
         {time_in_10cm:.1} s, correction {:.3} m, finished at {:?} s",
        trace.final_correction, trace.finished_at
    );
    assert!(
        worst_after < 0.1,
        "|true cross-track| after {settle} s: {worst_after:.3} m (within 10 cm from {time_in_10cm:.1} s)"
    );
    // Steady state: the correction is the map offset plus the GNSS bias
    // across the row (3 m + 1 m * cos 30 deg).
    let expect = 3.0 + bias[1] * 30f64.to_radians().cos();
    assert!(
        (trace.final_correction - expect).abs() < 0.1,
        "correction {} vs {expect}",
        trace.final_correction
    );
    assert!(trace.carrot_ahead, "the carrot fell behind the vehicle");
    let done = trace.finished_at.expect("finished");
    let last = trace.samples.last().unwrap();
    assert!(last.3 && last.2 >= 150.0 + 10.0 - FINISH_TOLERANCE_M);
    // ~170 m at ~2.85 m/s (first-order loop on a 3 m carrot).
    assert!(done > 50.0 && done < 75.0, "finished at {done}");
    assert_eq!(trace.rejected, 0);
    // No finish before the exit + run-out.
    assert!(trace.samples.iter().all(|s| !s.3 || s.2 >= 159.5));
}

fn steady_row() -> (RowGuidance, f64) {
    steady_row_with(&GuidanceConfig::default())
}

fn steady_row_with(cfg: &GuidanceConfig) -> (RowGuidance, f64) {
    steady(RowGuidance::new(
        cfg,
        [0.0, 0.0],
        [100.0, 0.0],
        -15.0,
        3.0,
        5.0,
        5.0,
        0.0,
    ))
}

/// `g` (a map row north from the origin) after 4 s of sightings of the
/// true row 2 m east of it (to the right going north), the vehicle on the
/// map row; and the time then.
fn steady(mut g: RowGuidance) -> (RowGuidance, f64) {
    let mut t = 0.0;
    for k in 0..60 {
        t = k as f64 / 15.0;
        let v = [3.0 * t, 0.0];
        let s = sighting(v, [0.0, 2.0], 0.0);
        assert_eq!(g.on_sighting(t, v, &s, 0.9), SightingUse::Accepted);
        g.setpoint(t, v);
    }
    (g, t)
}

#[test]
fn line_lost_clock_starts_at_the_entry() {
    let cfg = GuidanceConfig::default();
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 10.0, 5.0, 0.0);
    for k in 0..60 {
        assert!(!g.setpoint(k as f64 * 0.05, [-8.0, 0.0]).line_lost);
    }
    assert!(!g.setpoint(3.0, [0.5, 0.0]).line_lost);
    assert!(
        !g.setpoint(3.0 + cfg.line_lost_s - 0.01, [3.0, 0.0])
            .line_lost
    );
    assert!(
        g.setpoint(3.0 + cfg.line_lost_s + 0.01, [3.0, 0.0])
            .line_lost
    );
}

#[test]
fn line_lost_freezes_and_is_found_again() {
    for law in [Law::Kalman, Law::Pi] {
        line_lost_case(law);
    }
}

fn line_lost_case(law: Law) {
    let cfg = GuidanceConfig {
        law,
        ..GuidanceConfig::default()
    };
    let (mut g, t0) = steady_row_with(&cfg);
    assert!(!g.line_lost());
    assert!((g.cross_track_m().unwrap() + 2.0).abs() < 1e-9);
    assert!((g.observed_offset_m().unwrap() - 2.0).abs() < 1e-9);
    let c = g.correction_m();
    let i = g.compensator().i_m;
    assert!(c > 0.5, "the correction moves towards the true row: {c}");
    // No sighting: still tracking until line_lost_s has passed.
    let sp = g.setpoint(t0 + cfg.line_lost_s - 0.05, [3.0 * t0, 0.0]);
    assert!(!sp.line_lost);
    let sp = g.setpoint(t0 + cfg.line_lost_s + 0.05, [3.0 * t0, 0.0]);
    assert!(sp.line_lost && g.line_lost());
    assert!(g.compensator().frozen);
    assert!(g.cross_track_m().is_none());
    for k in 0..40 {
        let sp = g.setpoint(t0 + 1.1 + k as f64 * 0.05, [3.0 * t0, 0.0]);
        assert_eq!(sp.correction_m, c);
        assert!((sp.ne[1] - c).abs() < 1e-12, "set-point on the held line");
    }
    assert_eq!(g.compensator().i_m, i);
    // A low-confidence detection does not bring it back.
    let t1 = t0 + 3.5;
    let v = [3.0 * t1, 0.0];
    let s = sighting(v, [0.0, 2.0], 0.0);
    assert!(matches!(
        g.on_sighting(t1, v, &s, 0.1),
        SightingUse::Rejected(RejectReason::LowConfidence { .. })
    ));
    assert!(g.line_lost());
    // The next accepted one does; the PI without integrating across
    // the gap.
    assert_eq!(g.on_sighting(t1, v, &s, 0.9), SightingUse::Accepted);
    assert!(!g.line_lost() && !g.compensator().frozen);
    if law == Law::Pi {
        assert_eq!(g.compensator().i_m, i);
    }
}

#[test]
fn neighbour_row_and_cross_lines_are_rejected() {
    let (mut g, t0) = steady_row();
    let c = g.correction_m();
    let t = t0 + 1.0 / 15.0;
    let v = [3.0 * t, 0.0];
    // The neighbouring row, 7.5 m further right.
    let s = sighting(v, [0.0, 9.5], 0.0);
    match g.on_sighting(t, v, &s, 0.95) {
        SightingUse::Rejected(RejectReason::Jump { jump_m }) => {
            assert!((jump_m - 7.5).abs() < 0.1, "jump {jump_m}")
        }
        other => panic!("neighbour row {other:?}"),
    }
    // A line across the row (a road).
    let s = sighting(v, [0.0, 2.0], 40f64.to_radians());
    assert!(matches!(
        g.on_sighting(t, v, &s, 0.95),
        SightingUse::Rejected(RejectReason::WrongDirection { .. })
    ));
    let nan = RowSighting {
        right_m: f64::NAN,
        ..sighting(v, [0.0, 2.0], 0.0)
    };
    assert_eq!(
        g.on_sighting(t, v, &nan, 0.9),
        SightingUse::Rejected(RejectReason::NotFinite)
    );
    assert_eq!(g.correction_m(), c);
    // The same row flown the other way (direction 180 deg off) is
    // still the row: a line has no sense.
    let s = sighting(v, [0.0, 2.0], std::f64::consts::PI);
    assert_eq!(g.on_sighting(t, v, &s, 0.9), SightingUse::Accepted);
}

#[test]
fn the_row_chosen_is_the_one_nearest_where_it_is_expected_not_the_nadir() {
    // Flying north along the map row at east 0, the row expected 2 m
    // east of it (carried from the rows before). The vehicle is pushed
    // to east 7: the neighbour at east 10 is nearer its nadir than the
    // planned row at east 2.5.
    let cfg = GuidanceConfig::default();
    let g = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 2.0)
        .with_row_pitch(7.5);
    let x = g.expected();
    assert!(!x.acquired());
    assert_eq!(x.offset_m(), 2.0);
    let v = [10.0, 7.0];
    let candidates = [
        (sighting(v, [0.0, 10.0], 0.0), 0.9),
        // Nearer the expected offset, but too faint or across the row.
        (sighting(v, [0.0, 2.1], 0.0), 0.2),
        (sighting(v, [0.0, 2.0], 30f64.to_radians()), 0.9),
        (sighting(v, [0.0, 2.5], 0.0), 0.8),
        (sighting(v, [0.0, -5.0], 0.0), 0.9),
    ];
    assert_eq!(x.choose(v, &candidates), Some(3));
    assert_eq!(x.choose(v, &candidates[..3]), Some(0));
    assert_eq!(x.choose(v, &candidates[1..3]), None);
    let mut g = g;
    assert_eq!(
        g.on_sighting(0.0, v, &candidates[3].0, 0.8),
        SightingUse::Accepted
    );
    // Acquired: the expectation is now the row seen.
    let x = g.expected();
    assert!(x.acquired());
    assert!((x.offset_m() - 2.5).abs() < 1e-9, "{}", x.offset_m());
    assert!((g.correction_m() - 2.5).abs() < 1e-9);
}

#[test]
fn the_plants_edge_tells_the_row_from_its_neighbour() {
    // Flying north along the map row at east 0, the plant's first row:
    // the others lie west of it, 7.5 m apart. The map is off by half
    // the pitch: the planned row is 3.8 m east, its neighbour 3.7 m west,
    // nearer the map row.
    let cfg = GuidanceConfig::default();
    let v = [10.0, 0.0];
    let candidates = [
        (sighting(v, [0.0, -3.7], 0.0), 0.9),
        (sighting(v, [0.0, 3.8], 0.0), 0.9),
    ];
    let row = || {
        RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0)
            .with_row_pitch(7.5)
    };
    // Flying north, right is east: the other rows are to the left.
    let edge = RowPattern::new(&[-7.5, -15.0, -22.5]).unwrap();
    assert_eq!(
        row().expected().choose(v, &candidates),
        Some(0),
        "position alone"
    );
    let x = row().with_row_pattern(edge).expected();
    assert_eq!(x.choose(v, &candidates), Some(1), "the edge tells");
    // A row inside the plant, rows on both sides: nothing tells, the
    // nearest is taken as before.
    let inner = RowPattern::new(&[-7.5, 7.5, -15.0, 15.0]).unwrap();
    let x = row().with_row_pattern(inner).expected();
    assert_eq!(x.choose(v, &candidates), Some(0));
    // One line in view: nothing to weigh it against.
    let x = row().with_row_pattern(edge).expected();
    assert_eq!(x.choose(v, &candidates[..1]), Some(0));
    // A line far beyond what the pattern knows says nothing.
    let far = [
        (sighting(v, [0.0, -3.7], 0.0), 0.9),
        (sighting(v, [0.0, 40.0], 0.0), 0.9),
    ];
    assert_eq!(x.choose(v, &far), Some(0));
    // A line outwards of the edge row, more than half a pitch off, can
    // only be the edge row (the plant has no row there): taken at once;
    // once acquired, the expectation alone decides.
    let mut g = row().with_row_pattern(edge);
    assert_eq!(
        g.on_sighting(0.0, v, &candidates[1].0, 0.9),
        SightingUse::Accepted
    );
    assert_eq!(g.expected().choose(v, &candidates), Some(1));
    // The same line without the pattern, or one inwards nearer the
    // neighbour's place, is weighed a while first.
    let inwards = sighting(v, [0.0, -3.8], 0.0);
    for (mut g, s, miss) in [
        (row(), &candidates[1].0, 3.8),
        (row().with_row_pattern(edge), &inwards, -3.8),
    ] {
        assert_eq!(
            g.on_sighting(0.0, v, s, 0.9),
            SightingUse::Rejected(RejectReason::NearerNeighbour { miss_m: miss })
        );
        assert_eq!(g.on_sighting(1.5, v, s, 0.9), SightingUse::Accepted);
    }
    assert!(RowPattern::new(&[]).is_none() && RowPattern::new(&[f64::NAN, 0.0]).is_none());
}

#[test]
fn acquisition_waits_on_a_line_nearer_a_neighbours_place() {
    // The map row at east 0, nothing carried; rows 7.5 m apart. A line
    // 4.3 m east is nearer where the next row should be than this one.
    let cfg = GuidanceConfig::default();
    let v = [10.0, 0.5];
    let far = sighting(v, [0.0, 4.3], 0.0);
    let near = sighting(v, [0.0, -3.3], 0.0);
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0)
        .with_row_pitch(7.5);
    match g.on_sighting(0.0, v, &far, 0.9) {
        SightingUse::Rejected(RejectReason::NearerNeighbour { miss_m }) => {
            assert!((miss_m - 4.3).abs() < 1e-9, "{miss_m}")
        }
        other => panic!("{other:?}"),
    }
    assert!(!g.expected().acquired());
    assert_eq!(g.correction_m(), 0.0);
    let mut alone = g.clone();
    assert_eq!(g.on_sighting(0.1, v, &near, 0.9), SightingUse::Accepted);
    assert!((g.correction_m() + 3.3).abs() < 1e-9);
    // Alone in view for FAR_ACQUIRE_S, it is taken: the map may be off
    // by more than half the pitch.
    assert!(matches!(
        alone.on_sighting(0.9, v, &far, 0.9),
        SightingUse::Rejected(RejectReason::NearerNeighbour { .. })
    ));
    assert_eq!(alone.on_sighting(1.0, v, &far, 0.9), SightingUse::Accepted);
    assert!((alone.correction_m() - 4.3).abs() < 1e-9);
    // A row placed by the rows flown: the line alone at the neighbour's
    // place is the neighbour, however long it stays (the row just flown,
    // alone in view at this one's entry); the line at its place is taken.
    let mut learnt = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0)
        .with_row_pitch(7.5)
        .with_place_learnt();
    for k in 0..100 {
        assert!(matches!(
            learnt.on_sighting(0.1 * f64::from(k), v, &far, 0.9),
            SightingUse::Rejected(RejectReason::NearerNeighbour { .. })
        ));
    }
    assert!(!learnt.expected().acquired());
    assert_eq!(
        learnt.on_sighting(10.0, v, &near, 0.9),
        SightingUse::Accepted
    );
    assert!((learnt.correction_m() + 3.3).abs() < 1e-9);
    // A lone row (no pitch known) takes the first line it sees.
    let mut lone = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0);
    assert_eq!(lone.on_sighting(0.0, v, &far, 0.9), SightingUse::Accepted);
    // A pitch that is no distance is no gate.
    let lone = lone.with_row_pitch(f64::NAN);
    assert_eq!(lone.row_pitch_m, None);
}

#[test]
fn carrot_yaw_and_finish() {
    let mut cfg = GuidanceConfig::default();
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [0.0, 50.0], -15.0, 3.0, 5.0, 8.0, 1.5);
    // Flying east; right is south. The carried-over correction is used.
    let sp = g.setpoint(0.0, [0.0, -20.0]);
    assert_eq!(sp.carrot_along_m, -5.0, "clamped to entry - run_in");
    assert!((sp.ne[0] + 1.5).abs() < 1e-12 && (sp.ne[1] + 5.0).abs() < 1e-12);
    assert!((sp.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert_eq!(sp.down_m, -15.0);
    let sp = g.setpoint(0.1, [0.0, 20.0]);
    assert!((sp.carrot_along_m - 23.0).abs() < 1e-12, "3 m ahead");
    assert!((sp.velocity_ne[1] - 3.0).abs() < 1e-12);
    let sp = g.setpoint(0.2, [0.0, 57.4]);
    assert_eq!(sp.carrot_along_m, 58.0);
    assert!(!sp.finished && sp.velocity_ne[1] < 1.0);
    let sp = g.setpoint(0.3, [0.0, 57.6]);
    assert!(sp.finished);
    // Heading from vision: the yaw set-point follows the observed
    // direction (2 degrees off the map's), filtered.
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [0.0, 50.0], -15.0, 3.0, 5.0, 8.0, 0.0);
    let dir = std::f64::consts::FRAC_PI_2 + 2f64.to_radians();
    for k in 0..150 {
        let t = k as f64 / 15.0;
        let v = [0.0, 3.0 * t];
        g.on_sighting(t, v, &sighting(v, [0.0, 0.0], dir), 0.9);
    }
    let sp = g.setpoint(10.0, [0.0, 30.0]);
    assert!(
        (sp.yaw_rad - dir).abs() < 0.01f64.to_radians(),
        "yaw {}",
        sp.yaw_rad.to_degrees()
    );
    assert!(g.heading_error_deg().unwrap().abs() < 0.01);
    cfg.heading_from_vision = false;
    let mut g2 = RowGuidance::new(&cfg, [0.0, 0.0], [0.0, 50.0], -15.0, 3.0, 5.0, 8.0, 0.0);
    g2.on_sighting(0.0, [0.0, 0.0], &sighting([0.0, 0.0], [0.0, 0.0], dir), 0.9);
    assert!((g2.setpoint(0.0, [0.0, 0.0]).yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert!((g2.heading_error_deg().unwrap() + 2.0).abs() < 1e-9);
}

/// A row flown north at 3 m/s whose true row runs 2.9 degrees off the
/// map's (1 m east at the entry, 0.05 m more per metre along): the
/// corrected line moves across at 0.15 m/s. The autopilot's loop is
/// `x' = K (r - x) + v_ff`, its set-point at the vehicle's place along
/// the corrected line, as the runner sends it; a 15 fps camera, no GNSS
/// error. Returns the mean true cross-track from 20 s to 50 s.
fn fly_rotated_row(feed_forward: bool) -> f64 {
    let cfg = GuidanceConfig::default();
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [200.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0);
    let slope = 0.05;
    let true_e = |n: f64| 1.0 + slope * n;
    let (h, mut t, mut next_frame, mut next_sp) = (0.005, 0.0, 0.0, 0.0);
    let mut v = [-5.0, 0.0];
    let (mut sp, mut ff) = ([-5.0, 0.0], [0.0, 0.0]);
    let mut scored = Vec::new();
    while t < 50.0 {
        if t >= next_frame - 1e-9 {
            let psi = slope.atan();
            g.on_sighting(t, v, &sighting(v, [0.0, true_e(0.0)], psi), 0.9);
            next_frame += 1.0 / 15.0;
        }
        if t >= next_sp - 1e-9 {
            let out = g.setpoint(t, v);
            let back = out.carrot_along_m - out.along_m;
            sp = [out.ne[0] - back, out.ne[1]];
            ff = if feed_forward {
                out.velocity_ne
            } else {
                [out.speed_m_s, 0.0]
            };
            assert!((out.velocity_ne[0] - out.speed_m_s).abs() < 1e-9);
            next_sp += 0.05;
        }
        v = [
            v[0] + (K * (sp[0] - v[0]) + ff[0]) * h,
            v[1] + (K * (sp[1] - v[1]) + ff[1]) * h,
        ];
        if t >= 20.0 {
            scored.push(v[1] - true_e(v[0]));
        }
        t += h;
    }
    scored.iter().sum::<f64>() / scored.len() as f64
}

#[test]
fn a_line_moving_across_is_fed_forward() {
    // Without the row's direction in the feed-forward the position loop
    // trails the line by rate / K (0.15 / 0.95 = 0.16 m).
    let trailing = fly_rotated_row(false);
    assert!(trailing < -0.12, "{trailing:.3} m");
    let fed = fly_rotated_row(true);
    eprintln!("mean cross-track: {trailing:.3} m without, {fed:.3} m with the row's direction");
    assert!(
        fed.abs() < 0.03,
        "{fed:.3} m with the row's direction fed forward"
    );
    // The line lost: nothing across is fed forward past the horizon.
    let (mut g, t0) = steady_row();
    let sp = g.setpoint(
        t0 + 2.0 * GuidanceConfig::default().line_lost_s,
        [3.0 * t0, 0.0],
    );
    assert!(sp.line_lost);
    assert_eq!(sp.velocity_ne, [sp.speed_m_s, 0.0]);
}

/// A 200 s row flown north at 3 m/s, the true row 1 m east of the map
/// row. The autopilot's estimate is the SITL's (docs/sim.md): GNSS
/// fixes at 10 Hz with a Gauss-Markov bias (`sigma`, `tau`) across the
/// row and 0.3 m white noise, through the complementary filter
/// (k1 0.7, k2 0.25); the autopilot a first-order loop `x' = K (r - x)`
/// on that estimate. A 15 fps camera sees the true row with 5 cm noise,
/// each frame delivered 0.15 s after its exposure with the estimate of
/// that time; set-points at 20 Hz. Returns the RMS of the true
/// cross-track after the first 20 s.
fn drift_case(law: Law, sigma: f64, tau: f64, seed: u64) -> f64 {
    use crate::guidance::drift::tests::Normal;
    let cfg = GuidanceConfig {
        law,
        ..GuidanceConfig::default()
    };
    let (speed, length, o) = (3.0, 600.0, 1.0);
    let mut g = RowGuidance::new(
        &cfg,
        [0.0, 0.0],
        [length, 0.0],
        -15.0,
        speed,
        10.0,
        5.0,
        0.0,
    );
    let mut n = Normal::new(seed);
    let (k1, k2, fix_dt) = (0.7, 0.25, 0.1);
    let mut bias = sigma * n.next();
    let (mut e, mut ve) = (bias, 0.0);
    let mut y = [-10.0, 0.0];
    let mut sp = y;
    let (h, mut t) = (0.004, 0.0);
    let (mut next_fix, mut next_frame, mut next_sp) = (0.0, 0.0, 0.0);
    let mut queue: std::collections::VecDeque<(f64, f64, [f64; 2], RowSighting)> =
        Default::default();
    let (mut sum, mut count) = (0.0, 0);
    while t < 200.0 {
        if t >= next_fix - 1e-9 {
            let a = (-fix_dt / tau).exp();
            bias = a * bias + sigma * (1.0 - a * a).sqrt() * n.next();
            let innovation = bias + 0.3 * n.next() - e;
            e += k1 * fix_dt * innovation;
            ve += k2 * fix_dt * innovation;
            next_fix += fix_dt;
        }
        let est = [y[0], y[1] + e];
        if t >= next_frame - 1e-9 {
            let mut s = sighting(y, [0.0, o], 0.0);
            let noise = 0.05 * n.next();
            s.nearest_ne[1] += noise;
            s.right_m += noise;
            queue.push_back((t + 0.15, t, est, s));
            next_frame += 1.0 / 15.0;
        }
        while queue.front().is_some_and(|f| f.0 <= t + 1e-9) {
            let (_, tf, ef, s) = queue.pop_front().unwrap();
            g.on_sighting(tf, ef, &s, 0.9);
        }
        if t >= next_sp - 1e-9 {
            sp = g.setpoint(t, est).ne;
            next_sp += 0.05;
        }
        y = [
            y[0] + K * (sp[0] - est[0]) * h,
            y[1] + K * (sp[1] - est[1]) * h,
        ];
        e += ve * h;
        if t > 20.0 {
            sum += (y[1] - o).powi(2);
            count += 1;
        }
        t += h;
    }
    (sum / count as f64).sqrt()
}

#[test]
fn the_vehicle_waits_at_the_entry_until_it_is_on_the_corrected_line() {
    // A run-in too short to remove the map's 3 m error flying through.
    let bias = [0.0, 1.0];
    let worst_on_row = |cfg: &GuidanceConfig| {
        let trace = fly_from(cfg, 60.0, bias, 2.0);
        assert!(trace.finished_at.is_some(), "the row was never finished");
        trace
            .samples
            .iter()
            .filter(|s| s.2 >= 0.0)
            .map(|s| s.1.abs())
            .fold(0.0f64, f64::max)
    };
    let waits = worst_on_row(&GuidanceConfig::default());
    let through = worst_on_row(&GuidanceConfig {
        entry_hold_s: 0.0,
        ..GuidanceConfig::default()
    });
    eprintln!(
        "worst cross-track past the entry: waiting {waits:.3} m, flying through {through:.3} m"
    );
    assert!(
        waits < 0.4,
        "waiting at the entry: {waits:.3} m off the row"
    );
    assert!(through > 1.0, "flying through: {through:.3} m off the row");
}

#[test]
fn the_vehicle_searches_forward_for_a_row_that_starts_past_the_maps_entry() {
    // The map's entry 7 m before the true row's start: 3 m more than
    // the camera sees ahead from where the vehicle waits.
    let bias = [0.0, 1.0];
    let row_start = 7.0;
    let trace = fly_case(&GuidanceConfig::default(), 60.0, bias, 2.0, row_start);
    let worst = worst_over_row(&trace, row_start);
    let waited = (trace.samples.iter())
        .filter(|s| s.2 > 0.0 && s.2 < row_start)
        .count() as f64
        * 0.05;
    eprintln!("worst cross-track over the row {worst:.3} m, {waited:.1} s before it");
    assert!(worst < 0.4, "{worst:.3} m off the row over it");
}

/// The largest cross-track of a finished flight over the true row, which
/// starts `row_start` along the map row.
fn worst_over_row(trace: &Trace, row_start: f64) -> f64 {
    assert!(trace.finished_at.is_some(), "the row was never finished");
    let over_row: Vec<f64> = (trace.samples.iter())
        .filter(|s| s.2 >= row_start)
        .map(|s| s.1.abs())
        .collect();
    assert!(!over_row.is_empty(), "never over the row");
    over_row.into_iter().fold(0.0f64, f64::max)
}

#[test]
fn the_search_along_covers_the_maps_error_before_the_hold_runs_out() {
    // A row flown the other way starts at the map row's far end, where the
    // map's error along the row may put its entry 10 m or more before the
    // true row's start: more than the hold's while of creeping covers (the
    // vehicle lags the creeping stop by a metre or two), so the row would
    // be flown on the correction in force and met off the line.
    let bias = [0.0, 1.0];
    let cfg = GuidanceConfig::default();
    let row_start = VIEW_AHEAD_M + cfg.entry_hold_s * ENTRY_CREEP_M_S + 2.0;
    assert!(row_start <= VIEW_AHEAD_M + ENTRY_SEARCH_ALONG_M);
    let worst = worst_over_row(&fly_case(&cfg, 60.0, bias, 2.0, row_start), row_start);
    assert!(worst < 0.4, "{worst:.3} m off the row over it");
}

#[test]
fn the_search_sweeps_across_for_a_row_beside_the_cameras_view() {
    assert_eq!(sweep_across(0.0, 3.0), 0.0);
    assert!((sweep_across(1.5, 3.0) - 3.0).abs() < 1e-9);
    assert!((sweep_across(4.5, 3.0) + 3.0).abs() < 1e-9);
    assert!(sweep_across(6.0, 3.0).abs() < 1e-9);
    assert_eq!(sweep_across(5.0, 0.0), 0.0);
    // The true row 3.9 m right of the vehicle flying the map line, the
    // camera seeing 3 m either side: out of view at the entry.
    let bias = [0.0, 1.0];
    let worst_over_row = |cfg: &GuidanceConfig| {
        let view = View {
            row_start: 0.0,
            across: 3.0,
            edge: 0.0,
        };
        let trace = fly_seen(cfg, 60.0, bias, 2.0, view);
        assert!(trace.finished_at.is_some(), "the row was never finished");
        (trace.samples.iter())
            .filter(|s| s.2 >= 0.0)
            .map(|s| s.1.abs())
            .fold(0.0f64, f64::max)
    };
    let searched = worst_over_row(&GuidanceConfig {
        entry_search_across_m: 3.0,
        ..GuidanceConfig::default()
    });
    let along_only = worst_over_row(&GuidanceConfig::default());
    eprintln!("worst over the row: searching across {searched:.3} m, along only {along_only:.3} m");
    assert!(
        searched < 0.5,
        "searching across: {searched:.3} m off the row"
    );
    assert!(
        along_only > 3.0,
        "along only: {along_only:.3} m off the row"
    );
}

#[test]
fn a_row_seen_weakly_at_the_views_edge_draws_the_vehicle_over_it() {
    // The true row 3.9 m right of the vehicle on the map line; the
    // camera sees it sure within 3 m either side and, half cut by the
    // image's edge, weakly out to 4.5 m.
    let bias = [0.0, 1.0];
    let fly = |edge: f64| {
        let view = View {
            row_start: 0.0,
            across: 3.0,
            edge,
        };
        let trace = fly_seen(&GuidanceConfig::default(), 60.0, bias, 2.0, view);
        assert!(trace.finished_at.is_some(), "the row was never finished");
        (trace.samples.iter())
            .filter(|s| s.2 >= 0.0)
            .map(|s| s.1.abs())
            .fold(0.0f64, f64::max)
    };
    let (hinted, unseen) = (fly(1.5), fly(0.0));
    eprintln!("worst over the row: with the edge seen {hinted:.3} m, unseen {unseen:.3} m");
    assert!(
        hinted < 0.5,
        "with the edge seen: {hinted:.3} m off the row"
    );
    assert!(unseen > 3.0, "unseen: {unseen:.3} m off the row");
}

#[test]
fn a_hint_moves_the_wait_across_but_never_acquires() {
    let cfg = GuidanceConfig::default();
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
    let v = [-0.5, 0.0];
    assert!(g.setpoint(1.0, v).waiting_at_entry);
    let weak = sighting(v, [0.0, 4.0], 0.0);
    let mut last = g.setpoint(1.0, v);
    for k in 0..=30 {
        let t = 1.1 + 0.1 * k as f64;
        assert!(matches!(
            g.on_sighting(t, v, &weak, 0.3),
            SightingUse::Rejected(RejectReason::LowConfidence { .. })
        ));
        last = g.setpoint(t, v);
    }
    assert!(last.waiting_at_entry && g.observed_offset_m().is_none());
    assert!(
        (last.ne[1] - (4.0f64).min(ENTRY_HINT_M_S * 3.0)).abs() < 0.15,
        "the wait moved across to {:?}",
        last.ne
    );
    assert!(
        (last.carrot_along_m + ENTRY_WAIT_BEFORE_M).abs() < 1e-9,
        "no search along while a hint is seen: {}",
        last.carrot_along_m
    );
    // Too weak, or the wrong way: no hint.
    let mut g2 = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
    g2.setpoint(1.0, v);
    let cross = sighting(v, [0.0, 4.0], 1.0);
    for k in 0..=20 {
        let t = 1.1 + 0.1 * k as f64;
        g2.on_sighting(t, v, &weak, HINT_MIN_CONFIDENCE - 0.01);
        g2.on_sighting(t, v, &cross, 0.3);
        assert!(g2.setpoint(t, v).ne[1].abs() < 1e-9);
    }
    // Seen no more: back to the line.
    let back = g.setpoint(4.1 + ENTRY_SEARCH_S + 4.0, v);
    assert!(back.ne[1].abs() < 1e-9, "{:?}", back.ne);
    // Taken once sure: the correction jumps there, the waiting point
    // does not; it goes to the row at its pace.
    let sure = sighting(v, [0.0, 4.0], 0.0);
    assert_eq!(g.on_sighting(9.2, v, &sure, 0.9), SightingUse::Accepted);
    let on = g.setpoint(9.25, v);
    assert!((on.correction_m - 4.0).abs() < 0.1, "{on:?}");
    assert!(on.ne[1].abs() < 0.5, "the waiting point jumped: {on:?}");
    let mut t = 9.25;
    while t < 16.0 {
        t += 0.1;
        g.on_sighting(t, v, &sure, 0.9);
        g.setpoint(t, v);
    }
    let there = g.setpoint(t, v);
    assert!((there.ne[1] - there.correction_m).abs() < 1e-6, "{there:?}");
}

/// The flight's first row at the plant's edge, the other rows `pitch`
/// apart to its right, and a camera seeing `view` m either side at the
/// row's height (16 m, more when higher): the vehicle flies the map line
/// north from (0, 0), the planned (edge) row lies `edge_at` m right of
/// it. Each frame the vision side chooses among the rows in view as the
/// agent does ([`ExpectedRow::choose`]). Returns the median cross-track
/// to the planned row over the row and the entry's edge look.
fn fly_edge(edge_at: f64, pitch: f64, view: f64, look: bool) -> (f64, EdgeLook) {
    let cfg = GuidanceConfig::default();
    let length = 60.0;
    let pattern = RowPattern::new(&[pitch, 2.0 * pitch]).expect("a pattern");
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [length, 0.0], -16.0, 3.0, 5.0, 5.0, 0.0)
        .with_row_pitch(pitch)
        .with_row_pattern(pattern);
    let per_m = view / 16.0;
    if look {
        let climb = edge_look_climb_m(pitch, 16.0, per_m);
        g = g.with_edge_look(climb, climb.max(16.0));
    }
    let rows: Vec<f64> = (0..5).map(|k| edge_at + f64::from(k) * pitch).collect();
    let (mut v, mut sp) = ([-5.0, 0.0], [-5.0, 0.0]);
    let (mut height, mut height_sp) = (16.0, 16.0);
    let mut highest: f64 = 16.0;
    let (h, mut t, mut next_frame, mut next_sp) = (0.005, 0.0, 0.0, 0.0);
    let mut over_row = Vec::new();
    let mut edge = g.edge_look();
    while t < 120.0 {
        if t >= next_frame - 1e-9 {
            let seen: Vec<(RowSighting, f64)> = (rows.iter())
                .filter(|&&r| (r - v[1]).abs() <= per_m * height)
                .map(|&r| (sighting(v, [0.0, r], 0.0), 0.9))
                .collect();
            if let Some(k) = g.expected().choose(v, &seen) {
                g.on_sighting(t, v, &seen[k].0, 0.9);
            }
            next_frame += 0.1;
        }
        if t >= next_sp - 1e-9 {
            let out = g.setpoint(t, v);
            sp = out.ne;
            height_sp = -out.down_m;
            edge = g.edge_look();
            assert!(
                !(out.line_lost && matches!(edge, EdgeLook::Looking { .. })),
                "line lost during the look at {t:.2} s"
            );
            if (0.0..=length).contains(&out.along_m) && !out.waiting_at_entry {
                over_row.push((v[1] - edge_at).abs());
            }
            if out.finished {
                break;
            }
            next_sp += 0.05;
        }
        v = [v[0] + K * (sp[0] - v[0]) * h, v[1] + K * (sp[1] - v[1]) * h];
        // Up and down at the speed the look assumes.
        let dz = EDGE_CLIMB_M_S * h;
        height += (height_sp - height).clamp(-dz, dz);
        highest = highest.max(height);
        t += h;
    }
    over_row.sort_by(f64::total_cmp);
    assert!(!over_row.is_empty(), "the row was never flown");
    // Nothing found: it climbed all the way (a row found stops it early).
    if edge == (EdgeLook::Done { moved: 0 }) {
        let need = 16.0 + edge_look_climb_m(pitch, 16.0, per_m);
        assert!(
            highest >= need - 0.5,
            "climbed to {highest:.1} m of {need:.1}"
        );
    }
    assert!(
        (height - 16.0).abs() < 0.5,
        "the row flown at {height:.1} m"
    );
    (over_row[over_row.len() / 2], edge)
}

#[test]
fn a_row_beside_the_view_at_the_first_entry_is_found_from_higher_up() {
    // The map 5 m off across rows 12 m apart, the camera seeing 3.75 m
    // either side at the row's height: neither the row nor its neighbour
    // is in view where the vehicle waits.
    let (off, edge) = fly_edge(-5.0, 12.0, 3.75, false);
    assert!(
        off > 4.5,
        "without the climb the map line is flown: {off:.2} m"
    );
    // With it the camera climbs, sees both and the plant's edge, takes
    // the edge row, looks past it (nothing there) and comes back down
    // onto it.
    let (off, edge_on) = fly_edge(-5.0, 12.0, 3.75, true);
    assert!(off < 0.2, "{off:.2} m off the edge row");
    assert_eq!(edge_on, EdgeLook::Done { moved: 0 });
    assert_eq!(edge, EdgeLook::Off);
    // Nothing anywhere near: searched from above, then along the row at
    // its height, and flown on the map, the look not made.
    let (off, edge) = fly_edge(-60.0, 12.0, 3.75, true);
    assert!((off - 60.0).abs() < 0.5, "{off:.2} m");
    assert!(
        matches!(edge, EdgeLook::Pending { search_climb_m, .. } if search_climb_m == 0.0),
        "{edge:?}"
    );
}

#[test]
fn the_look_past_the_plants_edge_tells_the_edge_row_from_its_neighbour() {
    // The map line half a pitch from both: the edge row 3.9 m left,
    // its neighbour 3.6 m right, the camera seeing 3.75 m either side.
    let (off, edge) = fly_edge(-3.9, 7.5, 3.75, false);
    assert!(
        off > 7.0,
        "without the look the neighbour is flown: {off:.2} m"
    );
    assert_eq!(edge, EdgeLook::Off);
    let (off, edge) = fly_edge(-3.9, 7.5, 3.75, true);
    assert!(off < 0.2, "with the look: {off:.2} m off the edge row");
    assert_eq!(edge, EdgeLook::Done { moved: 1 });
    // The row taken is the edge row: nothing past it, flown as taken,
    // wherever it lies from the map's line (inwards, on it, outwards).
    for at in [3.6, 1.0, -2.0] {
        let (off, edge) = fly_edge(at, 7.5, 3.75, true);
        assert!(off < 0.2, "{off:.2} m off the edge row at {at} m");
        assert_eq!(edge, EdgeLook::Done { moved: 0 }, "the edge row at {at} m");
    }
    // A row on the map's line, or outwards of where the map puts the edge
    // row, is the inner neighbour when the map is off outwards by most of
    // the pitch (or GNSS bias adds to such a map error): the look finds
    // the edge row past it.
    for at in [-6.9, -8.5] {
        let (off, edge) = fly_edge(at, 7.5, 3.75, true);
        assert!(off < 0.2, "{off:.2} m off the edge row at {at} m");
        assert_eq!(edge, EdgeLook::Done { moved: 1 }, "the edge row at {at} m");
        let (off, _) = fly_edge(at, 7.5, 3.75, false);
        assert!(
            (off - 7.5).abs() < 0.3,
            "without the look {off:.2} m off the edge row at {at} m"
        );
    }
    // The map more than a pitch off outwards: the look finds the row
    // past the one taken, moves over it and looks again, until nothing
    // lies past the row it is over.
    let (off, edge) = fly_edge(-11.4, 7.5, 3.75, true);
    assert!(off < 0.2, "{off:.2} m off the edge row");
    assert_eq!(edge, EdgeLook::Done { moved: 2 });
    // Rows on both sides: no look is asked.
    let both = RowPattern::new(&[7.5, -7.5]).expect("a pattern");
    let g = RowGuidance::new(
        &GuidanceConfig::default(),
        [0.0, 0.0],
        [50.0, 0.0],
        -16.0,
        3.0,
        5.0,
        5.0,
        0.0,
    )
    .with_row_pitch(7.5)
    .with_row_pattern(both)
    .with_edge_look(10.0, 16.0);
    assert_eq!(g.edge_look(), EdgeLook::Off);
    // The climb: what the camera needs to see a pitch away, capped.
    // (7.5 + 1.5) m within three quarters of 0.5 m per metre: 24 m up.
    assert!((edge_look_climb_m(7.5, 8.0, 0.5) - 16.0).abs() < 1e-9);
    assert_eq!(edge_look_climb_m(7.5, 30.0, 0.5), 0.0);
    assert_eq!(edge_look_climb_m(100.0, 8.0, 0.5), EDGE_MAX_CLIMB_M);
    assert_eq!(edge_look_climb_m(f64::NAN, 8.0, 0.5), 0.0);
}

#[test]
fn the_correction_holds_while_the_look_sees_no_row() {
    // The row taken in the wait's first second, its offset seen moving at
    // 0.3 m/s (the camera climbing, the vehicle settling), then out of
    // view for the whole look: the correction stays where the row was
    // last seen, not walked on by that rate for the look's 14 s.
    let pitch = 7.5;
    let pattern = RowPattern::new(&[pitch, 2.0 * pitch]).expect("a pattern");
    let mut g = RowGuidance::new(
        &GuidanceConfig::default(),
        [0.0, 0.0],
        [60.0, 0.0],
        -16.0,
        3.0,
        5.0,
        5.0,
        0.0,
    )
    .with_row_pitch(pitch)
    .with_row_pattern(pattern)
    .with_edge_look(10.0, 10.0);
    // Where the first row waits: its run-in's start.
    let v = [-5.0, 0.0];
    let mut last_seen = 0.0;
    for k in 0..400 {
        let t = f64::from(k) * 0.05;
        if k <= 20 && k % 2 == 0 {
            last_seen = 1.0 + 0.3 * t;
            g.on_sighting(t, v, &sighting(v, [0.0, last_seen], 0.0), 0.9);
        }
        let sp = g.setpoint(t, v);
        assert!(
            (sp.correction_m - last_seen).abs() < 0.4,
            "{:.2} m at {t:.2} s, the row last seen at {last_seen:.2} m ({:?})",
            sp.correction_m,
            g.edge_look()
        );
    }
    assert!(
        matches!(g.edge_look(), EdgeLook::Done { .. }),
        "{:?}",
        g.edge_look()
    );
}

#[test]
fn the_search_stands_while_a_row_is_in_view_but_not_yet_taken() {
    let cfg = GuidanceConfig {
        entry_search_across_m: 3.0,
        ..GuidanceConfig::default()
    };
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0)
        .with_row_pitch(7.5);
    let v = [-0.5, 0.0];
    assert!(g.setpoint(1.0, v).waiting_at_entry);
    // A line where the neighbour should be, weighed for FAR_ACQUIRE_S.
    let far = sighting(v, [0.0, 4.3], 0.0);
    for k in 0..9 {
        let t = 1.5 + 0.1 * k as f64;
        assert!(matches!(
            g.on_sighting(t, v, &far, 0.9),
            SightingUse::Rejected(RejectReason::NearerNeighbour { .. })
        ));
        g.setpoint(t, v);
    }
    let stood = g.setpoint(3.0, v);
    assert!(
        (stood.carrot_along_m + ENTRY_WAIT_BEFORE_M).abs() < 1e-9,
        "crept with a row in view: {}",
        stood.carrot_along_m
    );
    assert!(
        stood.ne[1].abs() < 1e-9,
        "swept with a row in view: {:?}",
        stood.ne
    );
    // Nothing in view since: the search goes on (across first).
    let on = g.setpoint(5.0, v);
    assert!(on.ne[1] > 0.5, "no search without a row: {:?}", on.ne);
}

#[test]
fn the_wait_at_the_entry_ends_without_a_row_in_view() {
    let cfg = GuidanceConfig {
        entry_search_across_m: 3.0,
        ..GuidanceConfig::default()
    };
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
    let first = g.setpoint(0.0, [-5.0, 0.0]);
    assert!(first.waiting_at_entry && first.carrot_along_m <= 0.0);
    assert!(
        first.velocity_ne[0] > 0.0,
        "the run-in is flown towards the entry"
    );
    let at = g.setpoint(1.0, [-0.8, 0.0]);
    assert!(at.waiting_at_entry);
    assert!(at.velocity_ne[0] < 0.5, "slows down to wait at the entry");
    // Nothing in view: first a sweep across at the entry ...
    let a = cfg.entry_search_across_m;
    let sweep = sweep_period_s(a);
    let quarter = g.setpoint(1.0 + ENTRY_SEARCH_S + sweep / 4.0, [-0.5, 0.0]);
    assert!(quarter.waiting_at_entry);
    assert!((quarter.ne[1] - a).abs() < 1e-9, "{:?}", quarter.ne);
    assert!((quarter.carrot_along_m + ENTRY_WAIT_BEFORE_M).abs() < 1e-9);
    // ... then on along the row, on the line.
    let t = 1.0 + ENTRY_SEARCH_S + sweep + 2.0;
    let search = g.setpoint(t, [0.8, 0.0]);
    assert!(search.waiting_at_entry);
    assert!(search.ne[1].abs() < 1e-9, "{:?}", search.ne);
    assert!(
        (search.carrot_along_m - (2.0 * ENTRY_CREEP_M_S - ENTRY_WAIT_BEFORE_M)).abs() < 1e-9,
        "the search creeps at {ENTRY_CREEP_M_S} m/s: {}",
        search.carrot_along_m
    );
    // The hold counts once the search along has covered the map's error.
    let along_s = ENTRY_SEARCH_ALONG_M / ENTRY_CREEP_M_S;
    let held = g.setpoint(1.0 + ENTRY_SEARCH_S + sweep + cfg.entry_hold_s, [2.0, 0.0]);
    assert!(held.waiting_at_entry);
    let later = g.setpoint(
        1.0 + ENTRY_SEARCH_S + sweep + along_s + cfg.entry_hold_s,
        [2.0, 0.0],
    );
    assert!(!later.waiting_at_entry);
    assert_eq!(
        g.entry(),
        Entry::Released {
            timed_out: true,
            edge: EdgeLook::Off
        }
    );
    assert!(
        later.carrot_along_m > 0.5,
        "the row is flown on the correction in force"
    );
    // Past the entry already (a row resumed mid-way): no going back.
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [50.0, 0.0], -16.0, 3.0, 10.0, 5.0, 0.0);
    let mid = g.setpoint(0.0, [20.0, 0.0]);
    assert!(!mid.waiting_at_entry && mid.carrot_along_m > 20.0);
    assert_eq!(
        g.entry(),
        Entry::Released {
            timed_out: false,
            edge: EdgeLook::Off
        }
    );
}

#[test]
fn the_kalman_law_rejects_gnss_drift_the_pi_does_not() {
    let mean = |law, sigma, tau| (1..=3).map(|k| drift_case(law, sigma, tau, k)).sum::<f64>() / 3.0;
    let mut worst = (0.0f64, 0.0f64);
    for (sigma, tau) in [
        (0.5, 300.0),
        (1.5, 120.0),
        (1.0, 30.0),
        (3.0, 100.0),
        (3.0, 30.0),
    ] {
        let (kf, pi) = (mean(Law::Kalman, sigma, tau), mean(Law::Pi, sigma, tau));
        let d = 2.0 * sigma * sigma / tau;
        eprintln!(
            "drift sigma {sigma} m, tau {tau} s (2 sigma^2/tau {d:.3} m^2/s): \
             cross-track RMS Kalman {kf:.3} m, PI {pi:.3} m"
        );
        worst = (worst.0.max(kf), worst.1.max(pi));
    }
    assert!(worst.0 < 0.12, "Kalman law, worst RMS {:.3} m", worst.0);
    assert!(worst.1 > 0.25, "PI law, worst RMS {:.3} m", worst.1);
}

#[test]
fn config_is_flat_and_checked() {
    let c: GuidanceConfig = toml::from_str("kp = 0.5\nlookahead_s = 2.0").unwrap();
    assert_eq!(c.pi.kp, 0.5);
    assert_eq!(c.lookahead_s, 2.0);
    assert_eq!(c.pi.ki, PiConfig::default().ki);
    let err = toml::from_str::<GuidanceConfig>("look_ahead = 2.0").unwrap_err();
    assert!(err.to_string().contains("look_ahead"), "{err}");
    let back: GuidanceConfig =
        toml::from_str(&toml::to_string(&GuidanceConfig::default()).unwrap()).unwrap();
    assert_eq!(back, GuidanceConfig::default());
    let c: GuidanceConfig = toml::from_str("law = \"pi\"\ndrift_sigma_m = 1.0").unwrap();
    assert_eq!((c.law, c.drift.drift_sigma_m), (Law::Pi, 1.0));
    let err = toml::from_str::<GuidanceConfig>("law = \"lqr\"").unwrap_err();
    assert!(err.to_string().contains("lqr"), "{err}");
    GuidanceConfig::default().validate().unwrap();
    let d = GuidanceConfig::default();
    let bad = [
        (
            GuidanceConfig {
                lookahead_s: 0.0,
                ..d
            },
            "guidance.lookahead_s",
        ),
        (
            GuidanceConfig {
                line_lost_s: f64::NAN,
                ..d
            },
            "guidance.line_lost_s",
        ),
        (
            GuidanceConfig {
                min_confidence: 1.5,
                ..d
            },
            "guidance.min_confidence",
        ),
        (
            GuidanceConfig {
                heading_gain: -1.0,
                ..d
            },
            "guidance.heading_gain",
        ),
        (
            GuidanceConfig {
                max_heading_offset_deg: 90.0,
                ..d
            },
            "guidance.max_heading_offset_deg",
        ),
        (
            GuidanceConfig {
                max_sighting_jump_m: 0.0,
                ..d
            },
            "guidance.max_sighting_jump_m",
        ),
        (
            GuidanceConfig {
                entry_settle_m: 0.0,
                ..d
            },
            "guidance.entry_settle_m",
        ),
        (
            GuidanceConfig {
                entry_hold_s: f64::INFINITY,
                ..d
            },
            "guidance.entry_hold_s",
        ),
        (
            GuidanceConfig {
                entry_search_across_m: 1e9,
                ..d
            },
            "guidance.entry_search_across_m",
        ),
        (
            GuidanceConfig {
                pi: PiConfig { ki: -0.1, ..d.pi },
                ..d
            },
            "guidance.ki",
        ),
        (
            GuidanceConfig {
                drift: DriftConfig {
                    drift_tau_s: 0.0,
                    ..d.drift
                },
                ..d
            },
            "guidance.drift_tau_s",
        ),
    ];
    for (cfg, field) in bad {
        let msg = cfg.validate().unwrap_err().to_string();
        assert!(msg.contains(field), "{field}: {msg}");
    }
}

/// The flight's first row (at the plant's edge, rows `pitch` to its right)
/// starting `start` m along the map's line and lying `across` m right of
/// it, flown from the run-in's start (10 m before the entry); the camera
/// sees `per_m` m either side and 0.45 of that ahead per metre of height
/// (16 m), and a row only once 30 % of the view's length covers it.
/// Returns the worst cross-track over the true row and the along-track
/// place where the vehicle first was over it.
fn fly_first_row(start: f64, across: f64, per_m: f64) -> (f64, f64) {
    let cfg = GuidanceConfig::default();
    let (pitch, length, run_in) = (7.5, 60.0, 10.0);
    let pattern = RowPattern::new(&[pitch, 2.0 * pitch]).expect("a pattern");
    let climb = edge_look_climb_m(pitch, 16.0, per_m);
    let mut g = RowGuidance::new(
        &cfg,
        [0.0, 0.0],
        [length, 0.0],
        -16.0,
        3.0,
        run_in,
        5.0,
        0.0,
    )
    .with_row_pitch(pitch)
    .with_row_pattern(pattern)
    .with_edge_look(climb, climb.max(16.0));
    let (mut v, mut sp) = ([-run_in, 0.0], [-run_in, 0.0]);
    let (mut height, mut height_sp) = (16.0, 16.0);
    let (h, mut t, mut next_frame, mut next_sp) = (0.005, 0.0, 0.0, 0.0);
    let mut worst: f64 = 0.0;
    let mut first_over = f64::NAN;
    while t < 150.0 {
        if t >= next_frame - 1e-9 {
            let ahead = 0.45 * per_m * height;
            let seen_len = (v[0] + ahead).min(start + length) - (v[0] - ahead).max(start);
            let in_view = (across - v[1]).abs() <= per_m * height && seen_len >= 0.3 * 2.0 * ahead;
            if in_view {
                let s = sighting(v, [0.0, across], 0.0);
                if g.expected().choose(v, &[(s, 0.9)]).is_some() {
                    g.on_sighting(t, v, &s, 0.9);
                }
            }
            next_frame += 0.1;
        }
        if t >= next_sp - 1e-9 {
            let out = g.setpoint(t, v);
            sp = out.ne;
            height_sp = -out.down_m;
            if out.finished {
                break;
            }
            next_sp += 0.05;
        }
        if (start..=start + length).contains(&v[0]) {
            if first_over.is_nan() {
                first_over = v[0];
            }
            worst = worst.max((v[1] - across).abs());
        }
        v = [v[0] + K * (sp[0] - v[0]) * h, v[1] + K * (sp[1] - v[1]) * h];
        let dz = EDGE_CLIMB_M_S * h;
        height += (height_sp - height).clamp(-dz, dz);
        t += h;
    }
    (worst, first_over)
}

#[test]
fn the_first_row_is_found_before_its_first_panels_wherever_it_starts() {
    // The camera sees 4.8 m either side and 2.2 m ahead at the row's
    // height. The row starting under the run-in, before the map's entry,
    // at it or after it, 2.8 m across; or 5.5 m across (beside the view)
    // just ahead of the run-in's start, found from the search's climb; or
    // 4 m across, nearer where the map puts the next row (3.5 m), weighed
    // for a while before it is taken: every time the vehicle is on the
    // row's line before its first panels.
    for (start, across) in [
        (-9.0, 5.5),
        (0.0, 2.8),
        (-6.0, 2.8),
        (-3.0, 2.8),
        (4.0, 2.8),
        (4.0, 4.0),
    ] {
        let (worst, first) = fly_first_row(start, across, 0.3);
        assert!(
            worst < 0.3,
            "row from {start} m, {across} m across: {worst:.2} m off over it (first over at {first:.1} m)"
        );
    }
}

/// A row on pitch 8 m, steady 2 m east of the map row (see [`steady_row`]).
fn steady_row_on_pitch(pattern: Option<RowPattern>) -> (RowGuidance, f64) {
    let cfg = GuidanceConfig::default();
    let mut g = RowGuidance::new(&cfg, [0.0, 0.0], [100.0, 0.0], -15.0, 3.0, 5.0, 5.0, 0.0)
        .with_row_pitch(8.0);
    if let Some(p) = pattern {
        g = g.with_row_pattern(p);
    }
    steady(g)
}

/// Feeds the row at `east` m for `secs` at 15 fps from `t0`; the uses.
fn feed_row_at(g: &mut RowGuidance, t0: f64, secs: f64, east: f64) -> Vec<SightingUse> {
    (1..=(secs * 15.0) as usize)
        .map(|k| {
            let t = t0 + k as f64 / 15.0;
            let v = [3.0 * t, 0.0];
            let used = g.on_sighting(t, v, &sighting(v, [0.0, east], 0.0), 0.9);
            g.setpoint(t, v);
            used
        })
        .collect()
}

#[test]
fn a_row_seen_steadily_where_the_bias_moved_it_is_taken_there() {
    // The row held at 2 m now seen at 5.2 m (3.2 m over, beyond the 2.5 m
    // gate, nearer this row's place than the neighbour's 8 m away), and
    // never at 2 m: after a second of agreeing sightings it is the row.
    let (mut g, t) = steady_row_on_pitch(None);
    let uses = feed_row_at(&mut g, t, 2.0, 5.2);
    let first = uses
        .iter()
        .position(|u| matches!(u, SightingUse::Moved { .. }))
        .expect("the row was never taken where it is seen");
    assert!(
        uses[..first]
            .iter()
            .all(|u| matches!(u, SightingUse::Rejected(RejectReason::Jump { .. }))),
        "{uses:?}"
    );
    // Not before a second, nor much later.
    assert!((15..=17).contains(&first), "taken at sighting {first}");
    if let SightingUse::Moved { jump_m } = uses[first] {
        assert!((jump_m - 3.2).abs() < 0.1, "{jump_m}");
    }
    assert!(uses[first + 1..]
        .iter()
        .all(|u| *u == SightingUse::Accepted));
    assert!((g.correction_m() - 5.2).abs() < 0.3, "{}", g.correction_m());
}

#[test]
fn a_neighbour_or_a_flicker_beyond_the_gate_is_not_taken() {
    // The neighbour, a pitch over: rejected however long it is seen.
    let (mut g, t) = steady_row_on_pitch(None);
    let c = g.correction_m();
    let uses = feed_row_at(&mut g, t, 5.0, 10.0);
    assert!(uses
        .iter()
        .all(|u| matches!(u, SightingUse::Rejected(RejectReason::Jump { .. }))));
    assert_eq!(g.correction_m(), c);
    // Past half the pitch (4.5 m over, nearer where a neighbour would be):
    // not taken either.
    let (mut g, t) = steady_row_on_pitch(None);
    let uses = feed_row_at(&mut g, t, 5.0, 6.5);
    assert!(!uses.iter().any(|u| matches!(u, SightingUse::Moved { .. })));
    // 3.2 m over towards a row of the plant 6 m away (the pattern): nearer
    // that row's place, never taken.
    let (mut g, t) = steady_row_on_pitch(RowPattern::new(&[-6.0, 8.0]));
    let uses = feed_row_at(&mut g, t, 5.0, 2.0 - 3.2);
    assert!(!uses.iter().any(|u| matches!(u, SightingUse::Moved { .. })));
    // The row seen at its place between the far sightings: the count
    // starts again each time, and the far line is never taken.
    let (mut g, mut t) = steady_row_on_pitch(None);
    for _ in 0..6 {
        let far = feed_row_at(&mut g, t, 0.5, 5.2);
        assert!(!far.iter().any(|u| matches!(u, SightingUse::Moved { .. })));
        t += 0.5;
        let near = feed_row_at(&mut g, t, 0.2, 2.0);
        assert!(near.iter().all(|u| *u == SightingUse::Accepted));
        t += 0.2;
    }
    assert!((g.correction_m() - 2.0).abs() < 0.3);
}
