//! Commands to the autopilot with the COMMAND_ACK protocol: one
//! COMMAND_LONG, repeated until acknowledged or timed out, and the helpers
//! over it (arm, mode, take-off, land, return, message intervals).

use super::*;

/// COMMAND_LONG `cmd` and the result of its COMMAND_ACK: each of
/// `attempts` waits `timeout`, re-sent with confirmation + 1;
/// MAV_RESULT_IN_PROGRESS restarts the wait without a re-send.
pub(super) fn command(
    inner: &Inner,
    cmd: MavCmd,
    params: [f32; 7],
    timeout: Duration,
    attempts: u32,
) -> Result<MavResult, LinkError> {
    let _one = lock(&inner.command_lock);
    let target = target_of(&lock(&inner.state))?;
    let mut seen = lock(&inner.state).acks_received;
    for attempt in 0..attempts {
        let confirmation = attempt.min(255) as u8;
        send_command_long(inner, target, cmd, params, confirmation)?;
        let mut deadline = Instant::now() + timeout;
        let mut st = lock(&inner.state);
        loop {
            let fresh: Vec<_> = st
                .acks
                .iter()
                .filter(|(n, _)| *n > seen)
                .map(|(n, a)| (*n, a.clone()))
                .collect();
            for (n, ack) in fresh {
                seen = n;
                if ack.command != cmd {
                    continue;
                }
                if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
                    deadline = Instant::now() + timeout;
                } else {
                    return Ok(ack.result);
                }
            }
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                break;
            };
            st = inner.wait_changed(st, left);
        }
    }
    Err(LinkError::NoAck { cmd, attempts })
}

pub(super) fn send_command_long(
    inner: &Inner,
    (sys, comp): (u8, u8),
    cmd: MavCmd,
    p: [f32; 7],
    confirmation: u8,
) -> Result<(), LinkError> {
    send(
        inner,
        "COMMAND_LONG",
        &command_long((sys, comp), cmd, p, confirmation),
    )
}

/// COMMAND_LONG `cmd` with its seven parameters to (system, component);
/// `confirmation` counts the retransmissions (0 the first time).
pub fn command_long(
    (sys, comp): (u8, u8),
    cmd: MavCmd,
    p: [f32; 7],
    confirmation: u8,
) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: cmd,
        target_system: sys,
        target_component: comp,
        confirmation,
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL's second parameter for `rate_hz`: -1
/// stops the stream.
pub(super) fn interval_us(rate_hz: f64) -> Result<f32, LinkError> {
    if rate_hz == 0.0 {
        Ok(-1.0)
    } else if rate_hz.is_finite() && rate_hz > 0.0 {
        Ok((1e6 / rate_hz) as f32)
    } else {
        Err(LinkError::InvalidArgument {
            name: "message rate",
            problem: format!("must be >= 0 Hz, got {rate_hz}"),
        })
    }
}

impl Link {
    /// COMMAND_LONG to the autopilot, and the result of the COMMAND_ACK for
    /// `cmd`. Each attempt waits `command_timeout_ms`; an unanswered one is
    /// re-sent with confirmation + 1, up to `command_retries` times.
    /// MAV_RESULT_IN_PROGRESS restarts the wait of the attempt without a
    /// re-send. Any final result, accepted or not, is `Ok` (the caller
    /// decides); no final ACK at all is [`LinkError::NoAck`].
    pub fn command(&self, cmd: MavCmd, params: [f32; 7]) -> Result<MavResult, LinkError> {
        let cfg = &self.inner.cfg;
        command(
            &self.inner,
            cmd,
            params,
            Duration::from_millis(cfg.command_timeout_ms),
            cfg.command_retries.saturating_add(1),
        )
    }

    /// [`Link::command`], with anything but MAV_RESULT_ACCEPTED an error.
    pub(super) fn command_accepted(
        &self,
        what: String,
        cmd: MavCmd,
        p: [f32; 7],
    ) -> Result<(), LinkError> {
        match self.command(cmd, p)? {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            result => Err(LinkError::Denied { what, result }),
        }
    }

    /// Arms (`true`) or disarms the vehicle.
    pub fn arm(&self, arm: bool) -> Result<(), LinkError> {
        let what = if arm { "arm" } else { "disarm" };
        let p1 = if arm { 1.0 } else { 0.0 };
        self.command_accepted(
            what.into(),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// MAV_CMD_DO_SET_MODE with `mode` encoded for the autopilot heard in
    /// HEARTBEAT: PX4 takes (base mode, main mode, sub mode) in params 1-3,
    /// ArduPilot (base mode, mode number).
    pub fn set_mode(&self, mode: FlightMode) -> Result<(), LinkError> {
        let kind = self.autopilot().ok_or(LinkError::NotConnected {
            need: "the autopilot kind, to encode the flight mode",
        })?;
        let (base, custom) = mode
            .encode(kind)
            .ok_or_else(|| LinkError::ModeUnsupported {
                mode: mode.name(kind),
                kind,
            })?;
        let p = match kind {
            AutopilotKind::Px4 => [
                base as f32,
                ((custom >> 16) & 0xff) as f32,
                (custom >> 24) as f32,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            _ => [base as f32, custom as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        };
        self.command_accepted(
            format!("mode {}", mode.name(kind)),
            MavCmd::MAV_CMD_DO_SET_MODE,
            p,
        )
    }

    /// MAV_CMD_NAV_TAKEOFF to `rel_alt_m` above home. PX4 takes the
    /// altitude AMSL (home's altitude is added, so home must be known);
    /// ArduPilot takes it relative, and wants GUIDED and armed first.
    pub fn takeoff(&self, rel_alt_m: f64) -> Result<(), LinkError> {
        if !(rel_alt_m.is_finite() && rel_alt_m > 0.0) {
            return Err(LinkError::InvalidArgument {
                name: "takeoff altitude",
                problem: format!("must be a positive height above home [m], got {rel_alt_m}"),
            });
        }
        let (kind, home_amsl) = {
            let st = lock(&self.inner.state);
            let v = &st.view;
            let home = v
                .home
                .map(|h| h.alt_m)
                .or(v.global_position.map(|g| g.alt_m - g.relative_alt_m));
            (v.heartbeat.as_ref().map(|h| h.kind), home)
        };
        let p = if kind == Some(AutopilotKind::ArduPilot) {
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, rel_alt_m as f32]
        } else {
            let amsl = home_amsl.ok_or(LinkError::NoHome)? + rel_alt_m;
            // NaN: keep the current yaw and take off where we are.
            let nan = f32::NAN;
            [0.0, 0.0, 0.0, nan, nan, nan, amsl as f32]
        };
        self.command_accepted("takeoff".into(), MavCmd::MAV_CMD_NAV_TAKEOFF, p)
    }

    /// Lands where the vehicle is: MAV_CMD_NAV_LAND on PX4, LAND mode on
    /// ArduPilot (whose NAV_LAND as a command is not in every version).
    pub fn land(&self) -> Result<(), LinkError> {
        if self.autopilot() == Some(AutopilotKind::ArduPilot) {
            return self.set_mode(FlightMode::Land);
        }
        let nan = f32::NAN;
        self.command_accepted(
            "land".into(),
            MavCmd::MAV_CMD_NAV_LAND,
            [0.0, 0.0, 0.0, nan, nan, nan, nan],
        )
    }

    /// Returns to launch: MAV_CMD_NAV_RETURN_TO_LAUNCH on PX4, RTL mode on
    /// ArduPilot.
    pub fn return_to_launch(&self) -> Result<(), LinkError> {
        if self.autopilot() == Some(AutopilotKind::ArduPilot) {
            return self.set_mode(FlightMode::Rtl);
        }
        self.command_accepted(
            "return to launch".into(),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            [0.0; 7],
        )
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: `message_id` at `rate_hz`; 0 Hz
    /// stops the stream.
    pub fn set_message_interval(&self, message_id: u32, rate_hz: f64) -> Result<(), LinkError> {
        let us = interval_us(rate_hz)?;
        self.command_accepted(
            format!("message interval of message {message_id}"),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [message_id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }
}
