//! The sim's camera under ArduCopter: it follows ArduPilot's true pose on
//! SERIAL2, renders the scenario's plant and publishes frames and the
//! truth on Zenoh, on a thread of this process.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use rowpilot_bus::BusConfig;
use rowpilot_core::protocol::VehicleId;
use rowpilot_sim::external::{self, AutopilotUrl};
use rowpilot_sim::feed::{FeedConfig, FramePacing};
use rowpilot_sim::scenario::Scenario;

use crate::sitl::free_tcp;

/// The camera under ArduPilot, on a thread of this process.
pub struct Camera {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<anyhow::Result<external::CameraReport>>>,
    pub endpoint: String,
}

impl Camera {
    /// Starts it listening for Zenoh peers on a free port; with `frames`
    /// off it publishes the truth alone.
    pub fn start(
        scenario: &Scenario,
        mavlink_port: u16,
        vehicle: &VehicleId,
        frames: bool,
    ) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_tcp());
        let feed = FeedConfig {
            vehicle: vehicle.clone(),
            bus: BusConfig::peer(&[endpoint.as_str()], &[]),
            camera: frames,
            format: scenario.camera.format,
            pacing: FramePacing::Drop,
        };
        let url = AutopilotUrl::UdpIn(format!("127.0.0.1:{mavlink_port}"));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, scenario) = (stop.clone(), scenario.clone());
            std::thread::spawn(move || external::run_camera(&scenario, &url, &feed, &stop))
        };
        Self {
            stop,
            thread: Some(thread),
            endpoint,
        }
    }

    pub fn stop(mut self) -> anyhow::Result<external::CameraReport> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .expect("running")
            .join()
            .map_err(|_| anyhow::anyhow!("the camera thread panicked"))?
    }
}

impl Drop for Camera {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
