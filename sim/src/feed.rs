//! What the SITL publishes on the Zenoh bus: the downward camera's frames on
//! `rowpilot/<vehicle>/camera` and the ground truth on `rowpilot/sim/truth/<vehicle>`.
//!
//! It owns the SITL's session, the sim-time schedules of both streams, the
//! camera's world (the TRUE plant, as the test set draws it) and the render
//! worker. The sim loop calls [`SimFeed::observe`] once per pass; that call
//! never waits on rendering or on the network:
//!
//! - frame `k` is due at sim time `k / fps`. Its pose (true position and full
//!   attitude) is interpolated between the loop's two passes around that
//!   time (linear in position, slerp in attitude), so a frame shows where the
//!   vehicle was at its exposure, not at the pass that noticed it;
//! - the pose is handed to one worker thread through a bounded channel
//!   ([`QUEUE_DEPTH`]); the worker renders with the live renderer
//!   ([`LiveRenderer`]: one thread, its texture and tables kept across
//!   frames; the test set keeps the full renderer) and publishes the raw
//!   bytes with a
//!   [`FrameMeta`] attachment stamped with the exposure's sim time. No pose
//!   is attached: the agent must use the autopilot's ATTITUDE, as on a real
//!   vehicle. When the worker is behind, the frame is dropped and counted,
//!   never waited for ([`FramePacing::Drop`], a real camera's behaviour);
//!   or, in [`FramePacing::Lockstep`], the loop waits until each frame is
//!   published, so that a bench measures the guidance and not how fast
//!   this machine renders (PX4's Gazebo lockstep, for the camera);
//! - the truth ([`crate::truth::Truth`], JSON) goes out at [`TRUTH_RATE_HZ`] of sim time
//!   from the loop itself: it is a small message on a dropping publisher.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use rowpilot_bus::zenoh::qos::CongestionControl;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_bus::{self as bus, BusConfig, BusError};
use rowpilot_core::protocol::{self, FrameMeta, Payload, Topic, VehicleId};
use rowpilot_core::{CameraModel, PlantError};
use thiserror::Error;

use crate::camera::{LiveRenderer, Pose, PostFx};
use crate::scenario::{CameraFormat, Scenario};
use crate::sitl::Sitl;
use crate::world::{Look, Sun, World};

/// Rate of the truth messages on `rowpilot/sim/truth/<vehicle>`, in sim time [Hz].
pub const TRUTH_RATE_HZ: f64 = 20.0;

/// Frames waiting for the worker at most. One: a frame that would wait
/// longer than one render is already stale, better dropped for the next.
pub const QUEUE_DEPTH: usize = 1;

/// The vehicle id the SITL publishes under by default (`sim` is reserved
/// for the truth).
pub const DEFAULT_VEHICLE: &str = "sitl";

/// How long a lockstep wait for a frame goes before the autopilot's
/// keepalive runs again (wall time).
pub const KEEPALIVE_WAIT: Duration = Duration::from_millis(250);

/// Tolerance on sim-time comparisons (sums of controller periods).
const TIME_EPS_S: f64 = 1e-9;

/// Why the feed could not start.
#[derive(Debug, Error)]
pub enum FeedError {
    #[error("zenoh: {0}")]
    Bus(#[from] BusError),
    #[error("camera world: {0}")]
    World(#[from] PlantError),
    #[error("cannot start the camera worker thread: {0}")]
    Spawn(std::io::Error),
    #[error("camera worker: {0}")]
    Worker(String),
}

/// Whether the sim loop waits for the camera.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum FramePacing {
    /// A frame due while the worker is busy is dropped: the loop keeps
    /// real-time pace, as a real vehicle does with a slow camera.
    #[default]
    Drop,
    /// Every frame due is rendered and published before the loop passes
    /// its exposure: none is dropped, and the loop runs slower than asked
    /// when rendering cannot keep up (the real-time factor shows by how
    /// much).
    Lockstep,
}

/// What to publish and where.
#[derive(Debug, Clone, PartialEq)]
pub struct FeedConfig {
    pub vehicle: VehicleId,
    pub bus: BusConfig,
    /// Render and publish camera frames (off: truth only).
    pub camera: bool,
    pub format: CameraFormat,
    pub pacing: FramePacing,
}

/// What the feed did, for the run's report.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FeedReport {
    /// Frames whose time came (rendered, or dropped because the worker was
    /// busy).
    pub frames_due: u64,
    /// Frames dropped because the worker had not finished the previous one.
    pub frames_dropped: u64,
    pub frames_rendered: u64,
    pub frames_published: u64,
    /// Render time per frame (wall clock, the worker's), median and 95th
    /// percentile [ms]; `None` without frames.
    pub render_ms_p50: Option<f64>,
    pub render_ms_p95: Option<f64>,
    pub truth_published: u64,
    /// Failed puts (frames and truth), with the first failure's text.
    pub publish_errors: u64,
    pub first_error: Option<String>,
}

/// The camera's world: the scenario's TRUE plant with the test set's
/// default look (its panels, textured ground), lit by a sun from the
/// south-east at 55 degrees so that rows cast shadows as in the field, and
/// seeded with the scenario seed.
pub fn camera_world(scenario: &Scenario) -> Result<World, PlantError> {
    let look = Look {
        seed: scenario.seed,
        sun: Sun {
            azimuth_rad: 150f64.to_radians(),
            elevation_rad: 55f64.to_radians(),
            shadow_gain: 0.5,
        },
        ..Look::default()
    };
    World::new(scenario.true_plant(), look)
}

/// The image-space effects of frame `seq`: a mild illumination ramp,
/// vignetting and sensor noise whose seed follows the frame, so every frame
/// differs as a real sensor's do, yet any one can be rendered again
/// bit for bit. No optical blur: the live renderer's anti-aliased edges are
/// already as soft as a good lens, and it does not blur at all.
pub fn frame_post(scenario_seed: u64, seq: u64) -> PostFx {
    PostFx {
        gradient_amp: 0.08,
        gradient_dir_rad: 0.6,
        vignetting: 0.15,
        blur_sigma: 0.0,
        noise_sigma: 2.0,
        noise_seed: scenario_seed ^ seq.wrapping_mul(0x2545_f491_4f6c_dd1d),
    }
}

/// The bytes of one frame in `format` (rows top to bottom, no padding), as
/// the feed publishes them: the live renderer's ([`LiveRenderer`]), one-off.
/// The feed itself keeps one renderer for all its frames (same bytes, its
/// tables reused); this is for checking what it published.
pub fn render_frame(
    world: &World,
    cam: &CameraModel,
    pose: &Pose,
    format: CameraFormat,
    post: &PostFx,
) -> Vec<u8> {
    let mut r = LiveRenderer::new(world.clone(), *cam);
    render_frame_with(&mut r, pose, format, post)
}

/// [`render_frame`] with a renderer kept across frames.
pub fn render_frame_with(
    renderer: &mut LiveRenderer,
    pose: &Pose,
    format: CameraFormat,
    post: &PostFx,
) -> Vec<u8> {
    let mut rgb = Vec::new();
    renderer.render_rgb_into(pose, post, &mut rgb);
    match format {
        CameraFormat::Rgb8 => rgb,
        // ITU-R 601 weights, as OpenCV's RGB2GRAY (the `image` crate's own
        // conversion uses Rec. 709's).
        CameraFormat::Gray8 => rgb
            .chunks_exact(3)
            .map(|p| {
                ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32 + 500) / 1000) as u8
            })
            .collect(),
    }
}

/// The true pose of the vehicle at one loop pass.
#[derive(Debug, Clone, Copy)]
struct PoseSample {
    t: f64,
    position: Vector3<f64>,
    attitude: UnitQuaternion<f64>,
}

impl PoseSample {
    fn of(sitl: &Sitl) -> Self {
        let s = sitl.state();
        Self {
            t: sitl.time_s(),
            position: s.position_ned_m,
            attitude: s.attitude,
        }
    }

    /// The pose at `t` between `self` (earlier) and `later`.
    fn at(&self, later: &PoseSample, t: f64) -> PoseSample {
        let span = later.t - self.t;
        if span <= TIME_EPS_S {
            return *later;
        }
        let a = ((t - self.t) / span).clamp(0.0, 1.0);
        PoseSample {
            t,
            position: self.position.lerp(&later.position, a),
            attitude: self.attitude.slerp(&later.attitude, a),
        }
    }

    fn camera_pose(&self) -> Pose {
        let (roll, pitch, yaw) = self.attitude.euler_angles();
        Pose {
            position_ned: self.position,
            roll,
            pitch,
            yaw,
        }
    }
}

/// One frame for the worker.
struct FrameJob {
    seq: u64,
    time_s: f64,
    pose: Pose,
}

/// What the worker did.
#[derive(Default)]
struct WorkerStats {
    rendered: u64,
    published: u64,
    errors: u64,
    first_error: Option<String>,
    render_ms: Vec<f32>,
}

/// The camera half of the feed: its schedule and its worker.
struct CameraFeed {
    fps: f64,
    next_seq: u64,
    /// Frame `epoch_seq` is due at `epoch_t`, the next ones every `1 /
    /// fps`: the schedule starts again after a reboot, the seq goes on.
    epoch_seq: u64,
    epoch_t: f64,
    tx: Option<SyncSender<FrameJob>>,
    worker: Option<JoinHandle<WorkerStats>>,
    /// In lockstep, the worker's word that a frame is out (its seq).
    done: Option<Receiver<u64>>,
    due: u64,
    dropped: u64,
}

/// Everything the worker owns.
struct Worker {
    renderer: LiveRenderer,
    format: CameraFormat,
    seed: u64,
    session: Session,
    key: String,
    /// Lockstep: where the worker says each frame is out.
    done: Option<SyncSender<u64>>,
}

impl Worker {
    fn run(
        mut self,
        rx: Receiver<FrameJob>,
        ready: SyncSender<Result<(), BusError>>,
    ) -> WorkerStats {
        let mut stats = WorkerStats::default();
        let publisher = match bus::frame_publisher(&self.session, &self.key) {
            Ok(p) => {
                let _ = ready.send(Ok(()));
                p
            }
            Err(e) => {
                let _ = ready.send(Err(e));
                return stats;
            }
        };
        let (w, h) = (self.renderer.camera().width, self.renderer.camera().height);
        while let Ok(job) = rx.recv() {
            let t0 = Instant::now();
            let post = frame_post(self.seed, job.seq);
            let bytes = render_frame_with(&mut self.renderer, &job.pose, self.format, &post);
            stats
                .render_ms
                .push((t0.elapsed().as_secs_f64() * 1e3) as f32);
            stats.rendered += 1;
            let meta = FrameMeta {
                v: FrameMeta::VERSION,
                time_s: job.time_s,
                seq: job.seq,
                width: w,
                height: h,
                format: self.format.pixel_format(),
            };
            match bus::put_frame(&publisher, &meta, bytes) {
                Ok(()) => stats.published += 1,
                Err(e) => {
                    stats.errors += 1;
                    stats.first_error.get_or_insert_with(|| e.to_string());
                }
            }
            if let Some(done) = &self.done {
                let _ = done.send(job.seq);
            }
        }
        stats
    }
}

impl CameraFeed {
    fn start(
        scenario: &Scenario,
        session: &Session,
        key: String,
        format: CameraFormat,
        pacing: FramePacing,
    ) -> Result<Self, FeedError> {
        let (done_tx, done_rx) = match pacing {
            FramePacing::Drop => (None, None),
            FramePacing::Lockstep => {
                let (tx, rx) = mpsc::sync_channel(QUEUE_DEPTH);
                (Some(tx), Some(rx))
            }
        };
        let worker = Worker {
            renderer: LiveRenderer::new(camera_world(scenario)?, scenario.camera()),
            format,
            seed: scenario.seed,
            session: session.clone(),
            key,
            done: done_tx,
        };
        let (tx, rx) = mpsc::sync_channel(QUEUE_DEPTH);
        let (ready_tx, ready_rx) = mpsc::sync_channel(1);
        let handle = std::thread::Builder::new()
            .name("camera".into())
            .spawn(move || worker.run(rx, ready_tx))
            .map_err(FeedError::Spawn)?;
        // The publisher is declared in the worker (it borrows the session it
        // owns); its failure is the start's failure, not a silent feed.
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e.into()),
            Err(_) => return Err(FeedError::Worker("stopped before it started".into())),
        }
        Ok(Self {
            fps: scenario.camera.fps,
            next_seq: 0,
            epoch_seq: 0,
            epoch_t: 0.0,
            tx: Some(tx),
            worker: Some(handle),
            done: done_rx,
            due: 0,
            dropped: 0,
        })
    }

    /// Queues every frame due by `cur` (exposures in `(prev.t, cur.t]`).
    fn observe(
        &mut self,
        prev: Option<&PoseSample>,
        cur: &PoseSample,
        keepalive: &mut dyn FnMut(),
    ) {
        loop {
            let t = self.epoch_t + (self.next_seq - self.epoch_seq) as f64 / self.fps;
            if t > cur.t + TIME_EPS_S {
                return;
            }
            let sample = match prev {
                Some(p) if p.t < t => p.at(cur, t),
                _ => *cur,
            };
            let job = FrameJob {
                seq: self.next_seq,
                time_s: t,
                pose: sample.camera_pose(),
            };
            self.next_seq += 1;
            self.due += 1;
            if self.done.is_some() {
                self.lockstep(job, keepalive);
                continue;
            }
            let sent = self.tx.as_ref().map(|tx| tx.try_send(job));
            match sent {
                Some(Ok(())) => {}
                // Busy, or gone (its error is reported at the end): the
                // loop goes on either way.
                Some(Err(TrySendError::Full(_) | TrySendError::Disconnected(_))) | None => {
                    self.dropped += 1
                }
            }
        }
    }

    /// Hands `job` to the worker and waits until it is published. A worker
    /// gone (its error is reported at the end) counts the frame dropped.
    /// While it waits, `keepalive` runs every [`KEEPALIVE_WAIT`]: the
    /// autopilot's clock stands still, but its link must not look dead to
    /// the agent, which judges link loss in wall time (a real camera never
    /// stops the autopilot).
    fn lockstep(&mut self, job: FrameJob, keepalive: &mut dyn FnMut()) {
        let seq = job.seq;
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(job).is_ok());
        let out = sent
            && self
                .done
                .as_ref()
                .is_some_and(|d| await_frame(d, seq, KEEPALIVE_WAIT, keepalive));
        if !out {
            self.dropped += 1;
        }
    }

    fn finish(mut self) -> (u64, u64, WorkerStats) {
        // Closing the channel ends the worker after its current frame.
        self.tx = None;
        let stats = match self.worker.take().map(JoinHandle::join) {
            Some(Ok(s)) => s,
            Some(Err(_)) => WorkerStats {
                errors: 1,
                first_error: Some("camera worker panicked".into()),
                ..WorkerStats::default()
            },
            None => WorkerStats::default(),
        };
        (self.due, self.dropped, stats)
    }
}

/// Waits for the worker's word that frame `seq` is out, running
/// `keepalive` after each `every` without it. False when the worker is gone
/// or said another frame.
fn await_frame(
    done: &Receiver<u64>,
    seq: u64,
    every: Duration,
    keepalive: &mut dyn FnMut(),
) -> bool {
    loop {
        match done.recv_timeout(every) {
            Ok(s) => return s == seq,
            Err(RecvTimeoutError::Timeout) => keepalive(),
            Err(RecvTimeoutError::Disconnected) => return false,
        }
    }
}

/// The SITL's side of the bus.
pub struct SimFeed {
    session: Session,
    truth_key: String,
    next_truth: u64,
    truth_published: u64,
    errors: u64,
    first_error: Option<String>,
    camera: Option<CameraFeed>,
    prev: Option<PoseSample>,
}

impl SimFeed {
    /// Opens the session and starts the camera worker (if asked).
    pub fn start(config: &FeedConfig, scenario: &Scenario) -> Result<Self, FeedError> {
        let session = bus::open(&config.bus)?;
        let camera = if config.camera {
            Some(CameraFeed::start(
                scenario,
                &session,
                config.vehicle.key(Topic::Camera),
                config.format,
                config.pacing,
            )?)
        } else {
            None
        };
        Ok(Self {
            session,
            truth_key: config.vehicle.truth_key(),
            next_truth: 0,
            truth_published: 0,
            errors: 0,
            first_error: None,
            camera,
            prev: None,
        })
    }

    /// The session, for callers that publish or subscribe beside the feed.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Called once per loop pass with the Sitl as it is now: publishes the
    /// truth if due and queues the frames due. Never blocks on the network;
    /// waits for rendering only in [`FramePacing::Lockstep`].
    ///
    /// `keepalive` runs while a lockstep frame is awaited (see
    /// [`FramePacing::Lockstep`]): the caller's autopilot says it is alive.
    pub fn observe(&mut self, sitl: &Sitl, keepalive: &mut dyn FnMut()) {
        self.observe_sample(PoseSample::of(sitl), || sitl.truth(), keepalive);
    }

    /// [`Self::observe`] for a vehicle flown by another simulator (an
    /// external autopilot's SITL): its true pose at vehicle time `t`
    /// (position in the plant's NED frame, attitude body to NED), and its
    /// truth record, made only when one is due. The first time seen, and a
    /// time that went back (the autopilot rebooted), start both schedules
    /// from it.
    pub fn observe_pose(
        &mut self,
        t: f64,
        position: Vector3<f64>,
        attitude: UnitQuaternion<f64>,
        truth: impl FnOnce() -> protocol::Truth,
    ) {
        // The first pose, or a clock that went back: the schedules start
        // from this time, without a backlog of frames before it.
        if self.prev.is_none_or(|p| t + TIME_EPS_S < p.t) {
            self.prev = None;
            self.next_truth = (t * TRUTH_RATE_HZ).ceil().max(0.0) as u64;
            if let Some(cam) = &mut self.camera {
                cam.epoch_seq = cam.next_seq;
                cam.epoch_t = (t * cam.fps).ceil().max(0.0) / cam.fps;
            }
        }
        let cur = PoseSample {
            t,
            position,
            attitude,
        };
        // The external autopilot keeps its own link alive.
        self.observe_sample(cur, truth, &mut || {});
    }

    fn observe_sample(
        &mut self,
        cur: PoseSample,
        truth: impl FnOnce() -> protocol::Truth,
        keepalive: &mut dyn FnMut(),
    ) {
        let period = 1.0 / TRUTH_RATE_HZ;
        if cur.t + TIME_EPS_S >= self.next_truth as f64 * period {
            let payload = protocol::encode(&truth());
            // Dropping, not blocking, under congestion: the loop must not
            // wait for a slow subscriber.
            let r = self
                .session
                .put(&self.truth_key, payload)
                .congestion_control(CongestionControl::Drop)
                .wait();
            match r {
                Ok(()) => self.truth_published += 1,
                Err(e) => self.error(format!("zenoh put on {}: {e}", self.truth_key)),
            }
            // Counted, not summed: the k-th message is due at k / rate.
            self.next_truth = (cur.t / period + 1e-6).floor() as u64 + 1;
        }
        if let Some(cam) = &mut self.camera {
            cam.observe(self.prev.as_ref(), &cur, keepalive);
        }
        self.prev = Some(cur);
    }

    fn error(&mut self, what: String) {
        self.errors += 1;
        self.first_error.get_or_insert(what);
    }

    /// Stops the worker (after the frame it is rendering) and closes the
    /// session.
    pub fn finish(mut self) -> FeedReport {
        let mut report = FeedReport {
            truth_published: self.truth_published,
            ..FeedReport::default()
        };
        if let Some(cam) = self.camera.take() {
            let (due, dropped, mut stats) = cam.finish();
            report.frames_due = due;
            report.frames_dropped = dropped;
            report.frames_rendered = stats.rendered;
            report.frames_published = stats.published;
            stats.render_ms.sort_by(f32::total_cmp);
            let pct = |q: f64| {
                let n = stats.render_ms.len();
                (n > 0).then(|| stats.render_ms[((n - 1) as f64 * q).round() as usize] as f64)
            };
            report.render_ms_p50 = pct(0.5);
            report.render_ms_p95 = pct(0.95);
            self.errors += stats.errors;
            if let Some(e) = stats.first_error {
                self.first_error.get_or_insert(e);
            }
        }
        report.publish_errors = self.errors;
        report.first_error = self.first_error.take();
        let _ = self.session.close().wait();
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, n: f64, yaw_deg: f64) -> PoseSample {
        PoseSample {
            t,
            position: Vector3::new(n, 0.0, -10.0),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
        }
    }

    #[test]
    fn poses_are_interpolated_to_the_exposure() {
        let (a, b) = (sample(1.0, 0.0, 10.0), sample(1.01, 0.1, 12.0));
        let m = a.at(&b, 1.0025);
        assert!((m.position.x - 0.025).abs() < 1e-12);
        let yaw = m.camera_pose().yaw.to_degrees();
        assert!((yaw - 10.5).abs() < 1e-9, "{yaw}");
        // Out of the bracket: clamped to its ends, never extrapolated.
        assert_eq!(a.at(&b, 2.0).position, b.position);
    }

    #[test]
    fn frame_noise_differs_per_frame_but_not_per_render() {
        assert_eq!(frame_post(7, 3), frame_post(7, 3));
        assert_ne!(frame_post(7, 3).noise_seed, frame_post(7, 4).noise_seed);
    }

    #[test]
    fn a_slow_frame_keeps_the_autopilot_alive_while_it_is_awaited() {
        let (tx, rx) = mpsc::sync_channel(1);
        let (ping, pings) = mpsc::channel::<()>();
        // The frame is out only after two keepalives (or 5 s without them,
        // so a broken wait fails rather than hangs).
        let worker = std::thread::spawn(move || {
            for _ in 0..2 {
                let _ = pings.recv_timeout(Duration::from_secs(5));
            }
            tx.send(4).unwrap();
        });
        let mut calls = 0;
        let every = Duration::from_millis(20);
        let out = await_frame(&rx, 4, every, &mut || {
            calls += 1;
            let _ = ping.send(());
        });
        assert!(out);
        assert!(calls >= 2, "{calls} keepalives while the frame was awaited");
        worker.join().unwrap();
        // The worker gone: the next wait ends, it never hangs.
        assert!(!await_frame(&rx, 5, every, &mut || {}));
    }

    #[test]
    fn a_frame_out_of_turn_counts_as_not_out() {
        let (tx, rx) = mpsc::sync_channel(1);
        tx.send(3).unwrap();
        let mut calls = 0;
        assert!(!await_frame(&rx, 4, Duration::from_secs(5), &mut || {
            calls += 1
        }));
        assert_eq!(calls, 0, "no wait when the word is there");
    }
}
