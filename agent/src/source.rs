//! Camera sources: where the agent's frames come from, behind one trait.
//!
//! [`FrameSource`] hands out decoded frames with the time they were exposed
//! at. It owns the three sources of the agent: frames over Zenoh on
//! `rowpilot/<vehicle>/camera` (the SITL, or a camera bridge on a real
//! vehicle) whose metadata carries the vehicle time; a directory or glob of
//! image files replayed at a rate, stamped from a CSV or the rate; and, with
//! the cargo feature `v4l2`, a Video4Linux camera. A frame that cannot be
//! decoded is an error of that frame, not of the source: the caller logs it
//! and asks for the next.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use image::{DynamicImage, GrayImage, RgbImage};
use rowpilot_bus::zenoh::handlers::{RingChannel, RingChannelHandler};
use rowpilot_bus::zenoh::pubsub::Subscriber;
use rowpilot_bus::zenoh::sample::Sample;
use rowpilot_bus::zenoh::{Session, Wait};
use rowpilot_core::protocol::{FrameMeta, PixelFormat, Topic, VehicleId};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::vision::load;

/// One camera frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Exposure time, seconds of vehicle (or sim) time; for sources without
    /// one (files without a CSV, V4L2), seconds from the source's start.
    pub time_s: f64,
    /// Frame counter of the source.
    pub seq: u64,
    pub image: DynamicImage,
}

/// Why a source or one of its frames failed.
#[derive(Debug, Error)]
pub enum SourceError {
    #[error("camera.{field}: {what}")]
    Config { field: &'static str, what: String },
    #[error("camera frame {seq}: {what}")]
    BadFrame { seq: u64, what: String },
    #[error(transparent)]
    Load(#[from] load::LoadError),
    #[error("zenoh camera subscriber: {0}")]
    Bus(String),
    #[error("camera source ended")]
    Ended,
}

/// Where frames come from (the `[camera.source]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SourceConfig {
    /// Frames on `rowpilot/<vehicle>/camera` (the SITL's default).
    #[default]
    Zenoh,
    /// Image files replayed in name order.
    Files {
        /// A directory (every .png/.jpg/.jpeg/.tif/.tiff in it) or a glob
        /// pattern such as `flight/*.jpg`.
        path: PathBuf,
        /// Frames per second of the replay.
        #[serde(default = "default_rate")]
        rate_hz: f64,
        /// Optional CSV of `file,time_s` lines (a header line is allowed):
        /// the frames' times; without it frame i is at i / rate_hz.
        #[serde(default)]
        timestamps: Option<PathBuf>,
        /// Start again at the first file after the last.
        #[serde(default)]
        repeat: bool,
    },
    /// A Video4Linux camera (cargo feature `v4l2`).
    V4l2 {
        #[serde(default = "default_device")]
        device: PathBuf,
    },
}

fn default_rate() -> f64 {
    10.0
}

fn default_device() -> PathBuf {
    PathBuf::from("/dev/video0")
}

/// A stream of frames.
pub trait FrameSource: Send {
    /// The next frame, waiting at most `timeout`; `Ok(None)` when none came.
    /// After an `Err(BadFrame)` the source goes on.
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, SourceError>;
    /// Whether frame times are the vehicle's clock (else the agent maps
    /// them to it at arrival).
    fn vehicle_time(&self) -> bool;
    /// Frames the source dropped because the agent was slower than the
    /// camera.
    fn dropped(&self) -> u64 {
        0
    }
}

/// Opens the source `cfg` describes.
pub fn open(
    cfg: &SourceConfig,
    session: &Session,
    vehicle: &VehicleId,
) -> Result<Box<dyn FrameSource>, SourceError> {
    match cfg {
        SourceConfig::Zenoh => Ok(Box::new(ZenohSource::new(session, vehicle)?)),
        SourceConfig::Files {
            path,
            rate_hz,
            timestamps,
            repeat,
        } => Ok(Box::new(FileSource::new(
            path,
            *rate_hz,
            timestamps.as_deref(),
            *repeat,
        )?)),
        SourceConfig::V4l2 { device } => v4l2::open(device),
    }
}

/// Frames from Zenoh. The subscription keeps only the newest few frames:
/// a vision loop that fell behind should see the present, not a backlog.
pub struct ZenohSource {
    sub: Subscriber<RingChannelHandler<Sample>>,
    last_seq: Option<u64>,
    dropped: u64,
}

/// Frames kept waiting for the vision loop.
const ZENOH_QUEUE: usize = 2;

impl ZenohSource {
    pub fn new(session: &Session, vehicle: &VehicleId) -> Result<Self, SourceError> {
        let sub = session
            .declare_subscriber(vehicle.key(Topic::Camera))
            .with(RingChannel::new(ZENOH_QUEUE))
            .wait()
            .map_err(|e| SourceError::Bus(e.to_string()))?;
        Ok(Self {
            sub,
            last_seq: None,
            dropped: 0,
        })
    }
}

impl FrameSource for ZenohSource {
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, SourceError> {
        let sample = match self.sub.recv_timeout(timeout) {
            Ok(Some(s)) => s,
            Ok(None) => return Ok(None),
            Err(e) => return Err(SourceError::Bus(e.to_string())),
        };
        let (meta, bytes) = match rowpilot_bus::frame_of(&sample) {
            Ok(f) => f,
            Err(e) => {
                // The metadata may be readable although the bytes do not fit
                // it: then name the frame by its own seq, and do not count
                // it as dropped when the next one arrives.
                let seq = rowpilot_bus::attachment_of::<FrameMeta>(&sample)
                    .ok()
                    .map(|m| m.seq);
                let named = seq.unwrap_or(self.last_seq.map_or(0, |s| s + 1));
                if seq.is_some() {
                    self.last_seq = seq;
                }
                return Err(SourceError::BadFrame {
                    seq: named,
                    what: e.to_string(),
                });
            }
        };
        if let Some(last) = self.last_seq {
            self.dropped += meta.seq.saturating_sub(last + 1);
        }
        self.last_seq = Some(meta.seq);
        let bad = |what: &str| SourceError::BadFrame {
            seq: meta.seq,
            what: what.to_string(),
        };
        let image = match meta.format {
            PixelFormat::Gray8 => DynamicImage::ImageLuma8(
                GrayImage::from_raw(meta.width, meta.height, bytes)
                    .ok_or_else(|| bad("grey bytes do not fit the size"))?,
            ),
            PixelFormat::Rgb8 => DynamicImage::ImageRgb8(
                RgbImage::from_raw(meta.width, meta.height, bytes)
                    .ok_or_else(|| bad("RGB bytes do not fit the size"))?,
            ),
            PixelFormat::Jpeg => {
                let img = load::decode_image(Path::new("zenoh frame"), &bytes)?;
                if (img.width(), img.height()) != (meta.width, meta.height) {
                    return Err(bad("JPEG size differs from its metadata"));
                }
                img
            }
        };
        Ok(Some(Frame {
            time_s: meta.time_s,
            seq: meta.seq,
            image,
        }))
    }

    fn vehicle_time(&self) -> bool {
        true
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Image files replayed at a rate, paced by the wall clock.
pub struct FileSource {
    files: VecDeque<(PathBuf, f64)>,
    all: Vec<(PathBuf, f64)>,
    repeat: bool,
    period: Duration,
    next_due: Option<Instant>,
    seq: u64,
    /// Time offset added on each repeat so times keep increasing.
    lap_s: f64,
    span_s: f64,
}

const IMAGE_EXTENSIONS: [&str; 5] = ["png", "jpg", "jpeg", "tif", "tiff"];

impl FileSource {
    pub fn new(
        path: &Path,
        rate_hz: f64,
        timestamps: Option<&Path>,
        repeat: bool,
    ) -> Result<Self, SourceError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1000.0) {
            return Err(SourceError::Config {
                field: "source.rate_hz",
                what: format!("must be in (0, 1000], got {rate_hz}"),
            });
        }
        let files = list_images(path)?;
        let times = match timestamps {
            None => (0..files.len()).map(|i| i as f64 / rate_hz).collect(),
            Some(csv) => read_timestamps(csv, &files)?,
        };
        let all: Vec<(PathBuf, f64)> = files.into_iter().zip(times).collect();
        let span_s = all.last().map_or(0.0, |l| l.1) - all[0].1 + 1.0 / rate_hz;
        Ok(Self {
            files: all.iter().cloned().collect(),
            all,
            repeat,
            period: Duration::from_secs_f64(1.0 / rate_hz),
            next_due: None,
            seq: 0,
            lap_s: 0.0,
            span_s,
        })
    }
}

impl FrameSource for FileSource {
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<Frame>, SourceError> {
        if self.files.is_empty() {
            if !self.repeat {
                return Err(SourceError::Ended);
            }
            self.files = self.all.iter().cloned().collect();
            self.lap_s += self.span_s;
        }
        let now = Instant::now();
        let due = *self.next_due.get_or_insert(now);
        if due > now {
            let wait = due - now;
            if wait > timeout {
                std::thread::sleep(timeout);
                return Ok(None);
            }
            std::thread::sleep(wait);
        }
        self.next_due = Some(due + self.period);
        let (path, t) = self.files.pop_front().expect("refilled above");
        let seq = self.seq;
        self.seq += 1;
        let image = load::load_image(&path)?;
        Ok(Some(Frame {
            time_s: t + self.lap_s,
            seq,
            image,
        }))
    }

    fn vehicle_time(&self) -> bool {
        false
    }
}

/// The images of a directory, or of a glob pattern, in name order.
fn list_images(path: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let text = path.to_string_lossy();
    let mut files: Vec<PathBuf> = if text.contains(['*', '?', '[']) {
        glob::glob(&text)
            .map_err(|e| SourceError::Config {
                field: "source.path",
                what: format!("{text:?} is not a valid glob pattern: {e}"),
            })?
            .filter_map(Result::ok)
            .filter(|p| p.is_file())
            .collect()
    } else {
        let rd = std::fs::read_dir(path).map_err(|e| SourceError::Config {
            field: "source.path",
            what: format!("cannot list {}: {e}", path.display()),
        })?;
        rd.filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .and_then(|x| x.to_str())
                    .is_some_and(|x| IMAGE_EXTENSIONS.contains(&x.to_ascii_lowercase().as_str()))
            })
            .collect()
    };
    files.sort();
    if files.is_empty() {
        return Err(SourceError::Config {
            field: "source.path",
            what: format!("no image files at {}", path.display()),
        });
    }
    Ok(files)
}

/// Times for `files` from a `file,time_s` CSV; every file needs a line and
/// the times must increase.
fn read_timestamps(csv: &Path, files: &[PathBuf]) -> Result<Vec<f64>, SourceError> {
    let bad = |what: String| SourceError::Config {
        field: "source.timestamps",
        what,
    };
    let text = std::fs::read_to_string(csv)
        .map_err(|e| bad(format!("cannot read {}: {e}", csv.display())))?;
    let mut by_name = std::collections::HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || (i == 0 && line.to_ascii_lowercase().starts_with("file")) {
            continue;
        }
        let (name, t) = line.rsplit_once(',').ok_or_else(|| {
            bad(format!(
                "{} line {}: expected `file,time_s`",
                csv.display(),
                i + 1
            ))
        })?;
        let t: f64 = t.trim().parse().map_err(|_| {
            bad(format!(
                "{} line {}: {:?} is not a time in seconds",
                csv.display(),
                i + 1,
                t.trim()
            ))
        })?;
        if !t.is_finite() {
            return Err(bad(format!(
                "{} line {}: time not finite",
                csv.display(),
                i + 1
            )));
        }
        let base = Path::new(name.trim())
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        by_name.insert(base, t);
    }
    let mut times = Vec::with_capacity(files.len());
    for f in files {
        let name = f.file_name().unwrap_or_default().to_string_lossy();
        let t = *by_name
            .get(name.as_ref())
            .ok_or_else(|| bad(format!("{} has no time for {name}", csv.display())))?;
        if let Some(&prev) = times.last() {
            if t <= prev {
                return Err(bad(format!(
                    "{}: the time of {name} ({t}) does not follow the previous file's ({prev})",
                    csv.display()
                )));
            }
        }
        times.push(t);
    }
    Ok(times)
}

#[cfg(not(feature = "v4l2"))]
mod v4l2 {
    use super::*;

    pub fn open(device: &Path) -> Result<Box<dyn FrameSource>, SourceError> {
        Err(SourceError::Config {
            field: "source.kind",
            what: format!(
                "v4l2 ({}) needs an agent built with `--features v4l2`",
                device.display()
            ),
        })
    }
}

#[cfg(feature = "v4l2")]
mod v4l2 {
    //! A Video4Linux2 camera through the `v4l` crate, read as MJPEG (what
    //! USB and CSI inspection cameras offer at useful rates) or YUYV.
    use super::*;
    use v4l::buffer::Type;
    use v4l::io::traits::CaptureStream;
    use v4l::prelude::*;
    use v4l::video::Capture;

    pub fn open(device: &Path) -> Result<Box<dyn FrameSource>, SourceError> {
        let bad = |what: String| SourceError::Config {
            field: "source.device",
            what,
        };
        let dev = Device::with_path(device)
            .map_err(|e| bad(format!("cannot open {}: {e}", device.display())))?;
        let fmt = dev
            .format()
            .map_err(|e| bad(format!("{}: cannot read the format: {e}", device.display())))?;
        let fourcc = fmt.fourcc;
        if fourcc != v4l::FourCC::new(b"MJPG") && fourcc != v4l::FourCC::new(b"YUYV") {
            return Err(bad(format!(
                "{}: pixel format {fourcc} is neither MJPG nor YUYV",
                device.display()
            )));
        }
        Ok(Box::new(V4l2Source {
            dev,
            width: fmt.width,
            height: fmt.height,
            mjpeg: fourcc == v4l::FourCC::new(b"MJPG"),
            start: Instant::now(),
            seq: 0,
        }))
    }

    struct V4l2Source {
        dev: Device,
        width: u32,
        height: u32,
        mjpeg: bool,
        start: Instant,
        seq: u64,
    }

    impl FrameSource for V4l2Source {
        fn next_frame(&mut self, _timeout: Duration) -> Result<Option<Frame>, SourceError> {
            let mut stream = MmapStream::with_buffers(&self.dev, Type::VideoCapture, 2)
                .map_err(|e| SourceError::Bus(format!("v4l2 stream: {e}")))?;
            let (buf, _meta) = stream
                .next()
                .map_err(|e| SourceError::Bus(format!("v4l2 capture: {e}")))?;
            let seq = self.seq;
            self.seq += 1;
            let image = if self.mjpeg {
                load::decode_image(Path::new("v4l2 frame"), buf)?
            } else {
                // YUYV: the luminance is every other byte.
                let y: Vec<u8> = buf.iter().step_by(2).copied().collect();
                DynamicImage::ImageLuma8(GrayImage::from_raw(self.width, self.height, y).ok_or(
                    SourceError::BadFrame {
                        seq,
                        what: "YUYV buffer shorter than the frame".into(),
                    },
                )?)
            };
            Ok(Some(Frame {
                time_s: self.start.elapsed().as_secs_f64(),
                seq,
                image,
            }))
        }

        fn vehicle_time(&self) -> bool {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_png(dir: &Path, name: &str) {
        GrayImage::from_pixel(64, 48, image::Luma([100]))
            .save(dir.join(name))
            .unwrap();
    }

    #[test]
    fn files_replay_in_order_with_csv_times() {
        let dir = tempfile::tempdir().unwrap();
        for n in ["b.png", "a.png", "c.png"] {
            write_png(dir.path(), n);
        }
        std::fs::write(dir.path().join("notes.txt"), "not an image").unwrap();
        let csv = dir.path().join("t.csv");
        std::fs::write(&csv, "file,time_s\na.png,10.0\nb.png,10.5\nc.png,11.25\n").unwrap();
        let mut s = FileSource::new(dir.path(), 200.0, Some(&csv), false).unwrap();
        let mut times = vec![];
        while let Ok(f) = s.next_frame(Duration::from_secs(1)) {
            if let Some(f) = f {
                times.push((f.seq, f.time_s));
            }
        }
        assert_eq!(times, vec![(0, 10.0), (1, 10.5), (2, 11.25)]);
    }

    #[test]
    fn files_without_csv_are_stamped_by_the_rate_and_glob_works() {
        let dir = tempfile::tempdir().unwrap();
        for n in ["f1.png", "f2.png", "x.png"] {
            write_png(dir.path(), n);
        }
        let pattern = dir.path().join("f*.png");
        let mut s = FileSource::new(&pattern, 100.0, None, true).unwrap();
        let t: Vec<f64> = (0..4)
            .map(|_| {
                s.next_frame(Duration::from_secs(1))
                    .unwrap()
                    .unwrap()
                    .time_s
            })
            .collect();
        assert_eq!(t, vec![0.0, 0.01, 0.02, 0.03]);
    }

    #[test]
    fn bad_file_sources_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let e = FileSource::new(dir.path(), 10.0, None, false)
            .err()
            .unwrap();
        assert!(e.to_string().contains("camera.source.path"), "{e}");
        write_png(dir.path(), "a.png");
        let e = FileSource::new(dir.path(), 0.0, None, false).err().unwrap();
        assert!(e.to_string().contains("camera.source.rate_hz"), "{e}");
        let csv = dir.path().join("t.csv");
        std::fs::write(&csv, "other.png,1.0\n").unwrap();
        let e = FileSource::new(dir.path(), 10.0, Some(&csv), false)
            .err()
            .unwrap();
        assert!(e.to_string().contains("no time for a.png"), "{e}");
        std::fs::write(&csv, "a.png,soon\n").unwrap();
        let e = FileSource::new(dir.path(), 10.0, Some(&csv), false)
            .err()
            .unwrap();
        assert!(e.to_string().contains("\"soon\" is not a time"), "{e}");
    }

    #[test]
    fn a_corrupt_file_is_an_error_of_that_frame_only() {
        let dir = tempfile::tempdir().unwrap();
        write_png(dir.path(), "a.png");
        std::fs::write(dir.path().join("b.png"), b"not a png").unwrap();
        write_png(dir.path(), "c.png");
        let mut s = FileSource::new(dir.path(), 500.0, None, false).unwrap();
        assert!(s.next_frame(Duration::from_secs(1)).unwrap().is_some());
        assert!(s.next_frame(Duration::from_secs(1)).is_err());
        assert_eq!(
            s.next_frame(Duration::from_secs(1)).unwrap().unwrap().seq,
            2
        );
        assert!(matches!(
            s.next_frame(Duration::from_secs(1)),
            Err(SourceError::Ended)
        ));
    }

    #[test]
    fn source_config_reads_from_toml() {
        let c: SourceConfig = toml::from_str("kind = \"files\"\npath = \"x\"\n").unwrap();
        assert!(matches!(c, SourceConfig::Files { rate_hz, .. } if rate_hz == 10.0));
        let e = toml::from_str::<SourceConfig>("kind = \"webcam\"").unwrap_err();
        assert!(e.to_string().contains("webcam"), "{e}");
    }
}
