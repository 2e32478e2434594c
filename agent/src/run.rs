//! `rowpilot-agent run`: the onboard agent's threads and the topics they
//! talk on.
//!
//! It owns the wiring: one Zenoh session (liveliness token, the mission,
//! command and decision subscriptions, every publication of the agent), the
//! MAVLink [`Link`], the camera [`source`](crate::source), and three
//! threads:
//! - vision: each frame with the autopilot's attitude interpolated to its
//!   exposure and the position moved to it, through the
//!   [`VisionPipeline`] -> the `detection` (through the outbox) and overlay
//!   `frame` publications, and the sighting to the control loop;
//! - actions: the autopilot commands the runner asks for, issued in order,
//!   so that waiting for an acknowledgement never stalls the set-point
//!   stream;
//! - control (the caller's): woken by each MAVLink message, it runs the
//!   [`Runner`] at the set-point rate of vehicle time, streams its
//!   set-points, and publishes telemetry, progress, proposals and events.
//!
//! Time is the vehicle's: MAVLink `time_boot_ms` and the frames' own stamps
//! (docs/design.md), so the loop is the same in the SITL at 1x and at 10x.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::Context;
use image::DynamicImage;
use rowpilot_bus::zenoh::handlers::FifoChannelHandler;
use rowpilot_bus::zenoh::pubsub::Subscriber;
use rowpilot_bus::zenoh::sample::Sample;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_core::protocol::{
    Command, Decision, Event, EventKind, LinkHealth, MissionMsg, MissionState, OverlayMeta,
    Payload, Progress, Telemetry, Topic, VehicleId,
};
use rowpilot_core::GeoPoint;

use crate::config::AgentConfig;
use crate::guidance::{Attitude as GAttitude, ExpectedRow};
use crate::link::{Answer, Link, VehicleView};
use crate::outbox::{Outbox, OutboxStats};
use crate::pipeline::{FrameContext, Seen, VisionPipeline};
use crate::runner::{Action, Runner, VehicleNow};
use crate::source::{self, FrameSource, SourceError};

/// What a run did, for the caller's summary.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub frames: u64,
    pub detections: u64,
    pub setpoints: u64,
    pub bad_messages: u64,
    /// What the outbox put, skipped and failed.
    pub published: OutboxStats,
}

/// What the control loop tells the vision thread, refreshed at each tick.
#[derive(Debug, Clone, Copy, Default)]
struct ToVision {
    /// NED down of the panel surface (the height above it gives the GSD).
    panel_down: Option<f64>,
    /// Where guidance expects the row being flown, on a row.
    expected: Option<ExpectedRow>,
    /// The course of the row being flown or flown to [rad]: the detector
    /// looks for rows near that direction only.
    row_course_rad: Option<f64>,
}

/// Runs the agent until `stop` is set.
pub fn run(cfg: &AgentConfig, stop: &AtomicBool) -> anyhow::Result<RunSummary> {
    cfg.validate()?;
    let id = cfg.vehicle_id();
    let session = rowpilot_bus::open(&cfg.zenoh).context("zenoh")?;
    let _alive = session
        .liveliness()
        .declare_token(id.key(Topic::Alive))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh liveliness token: {e}"))?;
    let link = Arc::new(Link::open(&cfg.mavlink).context("mavlink")?);
    let source = if cfg.camera.enabled {
        Some(source::open(&cfg.camera.source, &session, &id).context("camera")?)
    } else {
        None
    };

    let sub = |t: Topic| -> anyhow::Result<Subscriber<FifoChannelHandler<Sample>>> {
        session
            .declare_subscriber(id.key(t))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber {}: {e}", id.key(t)))
    };
    let (missions, commands, decisions) = (
        sub(Topic::Mission)?,
        sub(Topic::Command)?,
        sub(Topic::Decision)?,
    );

    let (outbox, publisher) = Outbox::spawn(session.clone());
    let to_vision = Arc::new(Mutex::new(ToVision::default()));
    let local_stop = Arc::new(AtomicBool::new(false));
    let (seen_tx, seen_rx) = mpsc::sync_channel::<Seen>(16);
    let vision = match source {
        Some(source) => Some(spawn_vision(
            cfg,
            &session,
            &outbox,
            &id,
            source,
            link.clone(),
            to_vision.clone(),
            seen_tx,
            local_stop.clone(),
        )?),
        None => None,
    };
    let (act_tx, act_rx) = mpsc::channel::<Action>();
    let (res_tx, res_rx) = mpsc::channel::<(Action, Result<(), String>)>();
    let actions = spawn_actions(link.clone(), act_rx, res_tx);

    let mut control = Control {
        cfg,
        id: &id,
        outbox: outbox.clone(),
        link: &link,
        runner: Runner::new(cfg),
        summary: RunSummary::default(),
        last_tick: None,
        last_telemetry: None,
        last_progress: None,
        link_was_ok: false,
        streams_told: None,
        missing_told: Vec::new(),
        status_texts_seen: 0,
    };
    let result = control.run(
        stop, &missions, &commands, &decisions, &seen_rx, &act_tx, &res_rx, &to_vision,
    );
    local_stop.store(true, Ordering::Relaxed);
    drop(act_tx);
    let frames = vision.map_or(0, |v| v.join().unwrap_or(0));
    let _ = actions.join();
    // What is still waiting is put before the session closes.
    drop(control);
    drop(outbox);
    let published = publisher.join().unwrap_or_default();
    let mut summary = result?;
    summary.frames = frames;
    summary.published = published;
    Ok(summary)
}

struct Control<'a> {
    cfg: &'a AgentConfig,
    id: &'a VehicleId,
    outbox: Outbox,
    link: &'a Link,
    runner: Runner,
    summary: RunSummary,
    last_tick: Option<f64>,
    last_telemetry: Option<f64>,
    last_progress: Option<f64>,
    link_was_ok: bool,
    /// The boot whose stream answers were told.
    streams_told: Option<u64>,
    /// The required messages last said to be missing.
    missing_told: Vec<&'static str>,
    status_texts_seen: u64,
}

impl Control<'_> {
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        stop: &AtomicBool,
        missions: &Subscriber<FifoChannelHandler<Sample>>,
        commands: &Subscriber<FifoChannelHandler<Sample>>,
        decisions: &Subscriber<FifoChannelHandler<Sample>>,
        seen: &Receiver<Seen>,
        act_tx: &mpsc::Sender<Action>,
        results: &Receiver<(Action, Result<(), String>)>,
        to_vision: &Mutex<ToVision>,
    ) -> anyhow::Result<RunSummary> {
        let mut seq = 0;
        while !stop.load(Ordering::Relaxed) {
            seq = self.link.wait_update(seq, Duration::from_millis(20));
            let view = self.link.view();
            let now = vehicle_now(&view, self.link.heartbeat_ok());
            self.watch_link(&now);
            self.watch_streams(&view, now.time_s);
            self.relay_status_texts(&view);

            while let Ok(Some(s)) = missions.try_recv() {
                match rowpilot_bus::decode_sample::<MissionMsg>(&s) {
                    Ok(m) => {
                        let _ = self.runner.on_mission(m.mission);
                    }
                    Err(e) => self.bad_input("mission", &e.to_string(), now.time_s),
                }
            }
            while let Ok(Some(s)) = commands.try_recv() {
                match rowpilot_bus::decode_sample::<Command>(&s) {
                    Ok(c) => {
                        // The runner needs the vehicle's state to start.
                        self.runner.observe(now.clone());
                        self.runner.on_command(&c.id, c.command);
                    }
                    Err(e) => self.bad_input("command", &e.to_string(), now.time_s),
                }
            }
            while let Ok(Some(s)) = decisions.try_recv() {
                match rowpilot_bus::decode_sample::<Decision>(&s) {
                    Ok(d) => self.runner.on_decision(&d),
                    Err(e) => self.bad_input("decision", &e.to_string(), now.time_s),
                }
            }
            while let Ok(s) = seen.try_recv() {
                let used =
                    self.runner
                        .on_sighting(s.time_s, s.vehicle_ne, &s.sighting, s.confidence);
                let g = self.runner.guidance();
                tracing::debug!(
                    time_s = s.time_s,
                    vehicle_n = s.vehicle_ne[0],
                    vehicle_e = s.vehicle_ne[1],
                    right_m = s.sighting.right_m,
                    direction_deg = s.sighting.direction_rad.to_degrees(),
                    confidence = s.confidence,
                    correction_m = g.map(|g| g.correction_m()),
                    edge = ?g.map(|g| g.edge_look()),
                    "sighting -> {used:?}"
                );
            }
            while let Ok((a, r)) = results.try_recv() {
                self.runner.on_action_result(a, r);
            }

            let period = 1.0 / self.cfg.safety.setpoint_hz;
            // Vehicle time stands still while the autopilot is silent: a
            // lost link is acted on by the wall clock, at once.
            let due = !now.link_ok
                || self
                    .last_tick
                    .is_none_or(|l| now.time_s - l >= period - 1e-6 || now.time_s < l);
            if now.ned.is_some() && due {
                self.last_tick = Some(now.time_s);
                let tick = self.runner.tick(now.clone());
                *to_vision.lock().expect("vision lock") = ToVision {
                    panel_down: self.runner.panel_down(),
                    expected: self.runner.expected_row(),
                    row_course_rad: self.runner.row_course_rad(),
                };
                if let Some(sp) = tick.setpoint {
                    if self.link.send_position_target(&sp).is_ok() {
                        self.summary.setpoints += 1;
                    }
                }
                for a in tick.actions {
                    let _ = act_tx.send(a);
                }
            }
            self.publish(&view, &now);
        }
        Ok(self.summary.clone())
    }

    fn watch_link(&mut self, now: &VehicleNow) {
        // While commanding, the runner reports the loss with what it does
        // about it; otherwise it is said here.
        let commanding = matches!(
            self.runner.state(),
            MissionState::Arming
                | MissionState::TakingOff
                | MissionState::Transit
                | MissionState::OnRow
                | MissionState::Paused
        );
        if self.link_was_ok && !now.link_ok && !commanding {
            self.event(now.time_s, EventKind::LinkLost, "autopilot heartbeat lost");
        } else if !self.link_was_ok && now.link_ok {
            self.event(
                now.time_s,
                EventKind::LinkRegained,
                "autopilot heartbeat received",
            );
        }
        self.link_was_ok = now.link_ok;
    }

    /// Says what the autopilot answered to the stream requests, once all
    /// were answered on a boot, and which required messages the agent
    /// still waits for whenever that changes.
    fn watch_streams(&mut self, view: &VehicleView, time_s: f64) {
        if view.heartbeat.is_none() {
            return;
        }
        let answered = (view.streams.status.iter()).all(|s| s.answer != Answer::NotAsked);
        if answered && self.streams_told != Some(view.boots) {
            self.streams_told = Some(view.boots);
            let msg = format!("autopilot streams: {}", view.streams.summary());
            self.event(time_s, EventKind::Info, &msg);
        }
        let missing = view.streams.missing(std::time::Instant::now());
        if missing != self.missing_told {
            let msg = if missing.is_empty() {
                "autopilot telemetry complete".to_string()
            } else {
                format!("waiting for {} from the autopilot", missing.join(", "))
            };
            self.missing_told = missing;
            self.event(time_s, EventKind::Info, &msg);
        }
    }

    /// The autopilot's STATUSTEXTs (why an arming was refused, a failsafe)
    /// go out as events, as QGroundControl shows them.
    fn relay_status_texts(&mut self, view: &VehicleView) {
        let new = view.status_texts_total - self.status_texts_seen;
        self.status_texts_seen = view.status_texts_total;
        let skip = view.status_texts.len().saturating_sub(new as usize);
        let t = view.time_boot_s.unwrap_or(0.0);
        for st in view.status_texts.iter().skip(skip) {
            self.event(t, EventKind::Info, &format!("autopilot: {}", st.text));
        }
    }

    fn bad_input(&mut self, what: &str, e: &str, time_s: f64) {
        self.summary.bad_messages += 1;
        let msg = format!("{what} refused: {e}");
        let kind = if what == "mission" {
            EventKind::MissionRejected
        } else if what == "command" {
            EventKind::CommandRejected
        } else {
            EventKind::Info
        };
        self.event(time_s, kind, &msg);
    }

    fn event(&mut self, time_s: f64, kind: EventKind, message: &str) {
        let e = Event {
            v: Event::VERSION,
            time_s,
            kind,
            message: message.to_string(),
            ref_id: None,
            seq: 0,
        };
        self.outbox
            .must_arrive_numbered(&self.id.key(Topic::Event), e);
    }

    /// Hands what is due to the outbox; never waits on the ground link.
    fn publish(&mut self, view: &VehicleView, now: &VehicleNow) {
        let key = |t| self.id.key(t);
        for e in self.runner.take_events() {
            self.outbox.must_arrive_numbered(&key(Topic::Event), e);
        }
        if let Some(p) = self.runner.take_proposal() {
            self.outbox.must_arrive(&key(Topic::Proposal), &p);
        }
        let t = now.time_s;
        let progress_due = self.last_progress.is_none_or(|l| t - l >= 1.0 || t < l);
        if self.runner.take_progress_dirty() || progress_due {
            self.last_progress = Some(t);
            let (row_index, row_id) = self.runner.current_row().unzip();
            let p = Progress {
                v: Progress::VERSION,
                time_s: t,
                mission_id: self.runner.mission().map(|m| m.id.clone()),
                state: self.runner.state(),
                row_index,
                row_id,
                rows_total: self.runner.mission().map_or(0, |m| m.rows.len()),
                rows_done: self.runner.rows_done(),
                along_m: self.runner.along_m(),
            };
            self.outbox.must_arrive(&key(Topic::Progress), &p);
        }
        let telemetry_due = self
            .last_telemetry
            .is_none_or(|l| t - l >= 1.0 / self.cfg.publish.telemetry_hz - 1e-6 || t < l);
        if telemetry_due && view.time_boot_s.is_some() {
            self.last_telemetry = Some(t);
            let tm = telemetry(view, now, &self.runner);
            self.outbox.latest(&key(Topic::Telemetry), tm);
        }
    }
}

/// The runner's view of the vehicle from the link's.
fn vehicle_now(view: &VehicleView, link_ok: bool) -> VehicleNow {
    let hb = view.heartbeat.as_ref();
    VehicleNow {
        time_s: view.time_boot_s.unwrap_or(0.0),
        ned: view.local_position.as_ref().map(|p| p.ned),
        yaw_rad: view.attitude.as_ref().map_or(0.0, |a| a.yaw_rad),
        mode: hb.map(|h| h.mode),
        armed: hb.is_some_and(|h| h.armed),
        link_ok,
        home: view.home.as_ref().and_then(|h| {
            GeoPoint::new(h.lat_deg, h.lon_deg, h.alt_m)
                .ok()
                .map(|g| (g, h.ned))
        }),
        ardupilot: hb.is_some_and(|h| matches!(h.kind, crate::link::AutopilotKind::ArduPilot)),
        armable: view.prearm_ok.unwrap_or(true),
        boot: view.boots,
    }
}

fn telemetry(view: &VehicleView, now: &VehicleNow, r: &Runner) -> Telemetry {
    let hb = view.heartbeat.as_ref();
    let (row_index, row_id) = r.current_row().unzip();
    let g = r.guidance();
    Telemetry {
        v: Telemetry::VERSION,
        time_s: now.time_s,
        position_ned: view.local_position.as_ref().map_or([0.0; 3], |p| p.ned),
        velocity_ned: view.local_position.as_ref().map_or([0.0; 3], |p| p.vel),
        lat_deg: view.global_position.as_ref().map(|p| p.lat_deg),
        lon_deg: view.global_position.as_ref().map(|p| p.lon_deg),
        alt_m: view.global_position.as_ref().map(|p| p.alt_m),
        attitude_deg: view.attitude.as_ref().map_or([0.0; 3], |a| {
            [
                a.roll_rad.to_degrees(),
                a.pitch_rad.to_degrees(),
                a.yaw_rad.to_degrees(),
            ]
        }),
        mode: hb.map_or("UNKNOWN".into(), |h| h.mode.name(h.kind)),
        armed: hb.is_some_and(|h| h.armed),
        battery_pct: view.battery.as_ref().and_then(|b| b.remaining_pct),
        battery_v: view.battery.as_ref().and_then(|b| b.voltage_v),
        gnss_fix: view.gps.as_ref().map(|g| g.fix_type),
        satellites: view.gps.as_ref().map(|g| g.satellites),
        link: LinkHealth {
            autopilot: now.link_ok,
            heartbeat_age_s: hb.map_or(f64::INFINITY, |h| h.received.elapsed().as_secs_f64()),
            camera: true,
        },
        state: r.state(),
        row_index,
        row_id,
        cross_track_m: g.and_then(|g| g.cross_track_m()),
        heading_error_deg: g.and_then(|g| g.heading_error_deg()),
        correction_m: g.map_or(0.0, |g| g.correction_m()),
        compensator: r.compensator(),
        line_lost: r.line_lost(),
        seq: 0,
    }
}

/// The worker that issues the runner's autopilot commands in order.
fn spawn_actions(
    link: Arc<Link>,
    rx: Receiver<Action>,
    tx: mpsc::Sender<(Action, Result<(), String>)>,
) -> JoinHandle<()> {
    std::thread::spawn(move || {
        for a in rx {
            let r = match a {
                Action::SetMode(m) => link.set_mode(m),
                Action::Arm => link.arm(true),
                Action::Takeoff(h) => link.takeoff(h),
                Action::ReturnToLaunch => link.return_to_launch(),
                Action::Land => link.land(),
            };
            if tx.send((a, r.map_err(|e| e.to_string()))).is_err() {
                break;
            }
        }
    })
}

#[allow(clippy::too_many_arguments)]
fn spawn_vision(
    cfg: &AgentConfig,
    session: &Session,
    outbox: &Outbox,
    id: &VehicleId,
    mut source: Box<dyn FrameSource>,
    link: Arc<Link>,
    to_vision: Arc<Mutex<ToVision>>,
    seen: SyncSender<Seen>,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<JoinHandle<u64>> {
    let mut pipeline = VisionPipeline::new(cfg)?;
    let publish = cfg.publish.clone();
    let session = session.clone();
    let outbox = outbox.clone();
    let det_key = id.key(Topic::Detection);
    let frame_key = id.key(Topic::Frame);
    let event_key = id.key(Topic::Event);
    Ok(std::thread::spawn(move || {
        let overlay = rowpilot_bus::frame_publisher(&session, &frame_key).ok();
        let mut frames = 0u64;
        let mut last_overlay: Option<f64> = None;
        let mut bad_frames = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let frame = match source.next_frame(Duration::from_millis(100)) {
                Ok(Some(f)) => f,
                Ok(None) => continue,
                Err(SourceError::Ended) => break,
                Err(e) => {
                    bad_frames += 1;
                    // Every bad frame is counted; the first of a burst is told.
                    if bad_frames == 1 || bad_frames.is_multiple_of(100) {
                        let ev = Event {
                            v: Event::VERSION,
                            time_s: link.view().time_boot_s.unwrap_or(0.0),
                            kind: EventKind::Info,
                            message: format!("camera: {e} ({bad_frames} bad frames so far)"),
                            ref_id: None,
                            seq: 0,
                        };
                        outbox.must_arrive_numbered(&event_key, ev);
                    }
                    continue;
                }
            };
            frames += 1;
            let view = link.view();
            let time_s = if source.vehicle_time() {
                frame.time_s
            } else {
                view.time_boot_s.unwrap_or(frame.time_s)
            };
            let told = *to_vision.lock().expect("vision lock");
            let attitude = link.attitude_at(time_s).map(|a| GAttitude {
                roll_rad: a.roll_rad,
                pitch_rad: a.pitch_rad,
                yaw_rad: a.yaw_rad,
            });
            let ned = ned_at(&view, time_s);
            let height_m = ned.and_then(|ned| {
                let panel = told.panel_down?;
                rangefinder_height(&view, time_s).or(Some(panel - ned[2]))
            });
            let out = pipeline.process(&FrameContext {
                image: &frame.image,
                seq: frame.seq,
                time_s,
                now_s: view.time_boot_s,
                attitude,
                ned,
                height_m,
                expected: told.expected,
                row_course_rad: told.row_course_rad,
            });
            outbox.state(&det_key, &out.detection);
            if let Some(s) = out.seen {
                let _ = seen.try_send(s);
            }
            let due = publish.overlay_hz > 0.0
                && last_overlay
                    .is_none_or(|l| time_s - l >= 1.0 / publish.overlay_hz - 1e-6 || time_s < l);
            if let (true, Some(p)) = (due, overlay.as_ref()) {
                last_overlay = Some(time_s);
                if let Some((jpeg, ow, oh)) =
                    overlay_jpeg(&frame.image, publish.overlay_width, publish.jpeg_quality)
                {
                    let meta = OverlayMeta {
                        v: OverlayMeta::VERSION,
                        time_s,
                        seq: frame.seq,
                        width: ow,
                        height: oh,
                        scale: out.detection.width as f64 / ow as f64,
                        detection: out.detection,
                    };
                    let _ = rowpilot_bus::put_frame(p, &meta, jpeg);
                }
            }
        }
        frames
    }))
}

/// The autopilot's estimated position at `time_s`: LOCAL_POSITION_NED
/// moved along its velocity to the frame's time.
fn ned_at(view: &VehicleView, time_s: f64) -> Option<[f64; 3]> {
    let lp = view.local_position.as_ref()?;
    let dt = (time_s - lp.time_s).clamp(-0.5, 0.5);
    Some([
        lp.ned[0] + lp.vel[0] * dt,
        lp.ned[1] + lp.vel[1] * dt,
        lp.ned[2] + lp.vel[2] * dt,
    ])
}

/// Height above what is under the vehicle from a downward rangefinder
/// reading within 0.3 s of the frame: over a row that is the panel surface.
fn rangefinder_height(view: &VehicleView, time_s: f64) -> Option<f64> {
    let r = view.distance_sensor.as_ref()?;
    let a = view.attitude.as_ref()?;
    ((r.time_s - time_s).abs() < 0.3).then(|| r.distance_m * a.roll_rad.cos() * a.pitch_rad.cos())
}

/// The frame scaled to `width` and encoded as JPEG: (bytes, width, height).
fn overlay_jpeg(img: &DynamicImage, width: u32, quality: u8) -> Option<(Vec<u8>, u32, u32)> {
    let w = width.min(img.width()).max(1);
    let h = ((img.height() as u64 * w as u64) / img.width().max(1) as u64).max(1) as u32;
    let small = img.resize_exact(w, h, image::imageops::FilterType::Triangle);
    let mut out = Vec::with_capacity((w * h / 4) as usize);
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
    let rgb = small.to_rgb8();
    rgb.write_with_encoder(enc).ok()?;
    Some((out, w, h))
}
