//! COMMAND_LONG with PX4 habits (ArduPilot shares them), and the helpers the service uses.
//!
//! A command is transmitted with confirmation 0, then retransmitted with confirmation 1, 2, ...
//! every `command_retry_interval` until a COMMAND_ACK for that command id arrives, at most
//! `command_attempts` times. MAV_RESULT_IN_PROGRESS stops the retransmissions (the vehicle is
//! working on it) and the wait goes on for the final result within the same time budget.
//! Commands on one link are serialized: COMMAND_ACK names only the command, and PX4 handles one
//! at a time.

use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavMessage, MavModeFlag, MavResult, COMMAND_LONG_DATA};
use tokio::sync::broadcast::error::RecvError;
use tokio::time::Instant;

use super::error::LinkError;
use super::px4::{self, Px4Mode};
use super::LinkHandle;

/// How [`LinkHandle::accepted_with_backoff`] words a refusal.
pub(super) struct Refusals<'a> {
    /// The log's name for the request ("arming").
    pub action: &'a str,
    /// Still TEMPORARILY_REJECTED after the last attempt.
    pub still_busy: &'a str,
    /// DENIED.
    pub denied: &'a str,
    /// Any other result.
    pub other: &'a str,
}

impl LinkHandle {
    /// Send a COMMAND_LONG and wait for its COMMAND_ACK, retransmitting as described in the
    /// module docs. Returns the vehicle's result, whatever it is; only a missing ACK (or a closed
    /// link) is an error.
    pub async fn command_long(
        &self,
        command: MavCmd,
        params: [f32; 7],
    ) -> Result<MavResult, LinkError> {
        let inner = &self.inner;
        let shared = &inner.shared;
        let settings = &shared.settings;
        let _serial = inner.command_lock.lock().await;
        let mut acks = inner.acks.subscribe();
        let started = Instant::now();
        let attempts = settings.command_attempts.max(1);
        let mut transmissions = 0u32;
        let mut in_progress = false;
        for slot in 0..attempts {
            if shared.closed.load(std::sync::atomic::Ordering::Acquire) {
                return Err(LinkError::Closed {
                    link: self.id().clone(),
                });
            }
            if !in_progress {
                let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: params[0],
                    param2: params[1],
                    param3: params[2],
                    param4: params[3],
                    param5: params[4],
                    param6: params[5],
                    param7: params[6],
                    command,
                    target_system: shared.id.sysid,
                    target_component: settings.vehicle_compid,
                    confirmation: slot.min(255) as u8,
                });
                shared.send(&msg);
                transmissions += 1;
            }
            let deadline = Instant::now() + settings.command_retry_interval;
            loop {
                match tokio::time::timeout_at(deadline, acks.recv()).await {
                    Err(_) => break,
                    Ok(Ok(ack)) if ack.command == command => {
                        if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
                            in_progress = true;
                            continue;
                        }
                        tracing::debug!(link = %shared.id, ?command, result = ?ack.result, transmissions, "command acknowledged");
                        return Ok(ack.result);
                    }
                    Ok(Ok(_)) | Ok(Err(RecvError::Lagged(_))) => continue,
                    Ok(Err(RecvError::Closed)) => {
                        return Err(LinkError::Closed {
                            link: self.id().clone(),
                        })
                    }
                }
            }
        }
        Err(LinkError::CommandTimeout {
            link: self.id().clone(),
            command,
            attempts: transmissions,
            waited: started.elapsed(),
        })
    }

    /// [`Self::command_long`] that must be ACCEPTED; anything else becomes
    /// [`LinkError::CommandRejected`] with `hint`.
    pub(super) async fn command_accepted(
        &self,
        command: MavCmd,
        params: [f32; 7],
        hint: &str,
    ) -> Result<(), LinkError> {
        match self.command_long(command, params).await? {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            result => Err(self.rejected(command, result, 1, hint.to_string())),
        }
    }

    fn rejected(
        &self,
        command: MavCmd,
        result: MavResult,
        attempts: u32,
        hint: String,
    ) -> LinkError {
        LinkError::CommandRejected {
            link: self.id().clone(),
            command,
            result,
            attempts,
            hint,
        }
    }

    /// Arm (MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1). TEMPORARILY_REJECTED is retried with
    /// exponential back-off (`arm_backoff` doubling up to `arm_backoff_max`, `arm_attempts`
    /// times); DENIED and any other refusal give up at once.
    pub async fn arm(&self) -> Result<(), LinkError> {
        let hints = Refusals {
            action: "arming",
            still_busy: "arming still temporarily rejected, giving up: the vehicle is not ready \
                         (pre-arm checks pending, estimator not converged?)",
            denied: "arming denied: the vehicle refuses to arm in its current state (a \
                     pre-arm check failed or a failsafe holds); not retrying",
            other: "arming refused; not retrying",
        };
        self.accepted_with_backoff(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            &hints,
        )
        .await
    }

    /// [`Self::command_long`] until ACCEPTED: TEMPORARILY_REJECTED ("not now") is retried with
    /// the arming back-off (`arm_backoff` doubling up to `arm_backoff_max`, `arm_attempts`
    /// times); any other refusal gives up at once. `hints` word the errors.
    pub(super) async fn accepted_with_backoff(
        &self,
        cmd: MavCmd,
        params: [f32; 7],
        hints: &Refusals<'_>,
    ) -> Result<(), LinkError> {
        let s = self.settings().clone();
        let attempts = s.arm_attempts.max(1);
        let mut backoff = s.arm_backoff;
        let mut attempt = 1;
        loop {
            let result = self.command_long(cmd, params).await?;
            let hint = match result {
                MavResult::MAV_RESULT_ACCEPTED => return Ok(()),
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED if attempt < attempts => {
                    tracing::info!(link = %self.id(), attempt, ?backoff, "{} temporarily rejected, retrying", hints.action);
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(s.arm_backoff_max);
                    attempt += 1;
                    continue;
                }
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED => hints.still_busy,
                MavResult::MAV_RESULT_DENIED => hints.denied,
                _ => hints.other,
            };
            return Err(self.rejected(cmd, result, attempt, hint.to_string()));
        }
    }

    /// Disarm; `force` adds PX4's magic 21196 in param2 (disarms even in flight).
    pub async fn disarm(&self, force: bool) -> Result<(), LinkError> {
        let p2 = if force { px4::FORCE_DISARM_MAGIC } else { 0.0 };
        self.command_accepted(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
            if force {
                "forced disarm refused"
            } else {
                "disarm refused (PX4 refuses a normal disarm in flight; use force)"
            },
        )
        .await
    }

    /// Switch to a PX4 custom mode with MAV_CMD_DO_SET_MODE (param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    /// param2 = main mode, param3 = sub mode); see [`px4::main_mode`] and [`px4::auto_sub_mode`].
    pub async fn set_px4_mode(&self, main: u8, sub: u8) -> Result<(), LinkError> {
        let cmd = MavCmd::MAV_CMD_DO_SET_MODE;
        let flag = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        let params = [flag, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0];
        if main != px4::main_mode::OFFBOARD {
            let mode = Px4Mode { main, sub };
            return self
                .command_accepted(cmd, params, &format!("mode {mode} refused"))
                .await;
        }
        // PX4 answers TEMPORARILY_REJECTED until it has seen the setpoint stream for a whole
        // second; a loaded host or a lossy radio can delay that, so OFFBOARD is retried as
        // arming is.
        let hints = Refusals {
            action: "OFFBOARD",
            still_busy: "OFFBOARD still temporarily rejected, giving up: PX4 accepts it only \
                         while setpoints have been streaming at > 2 Hz for the last second",
            denied: "OFFBOARD refused (denied); not retrying",
            other: "OFFBOARD refused; not retrying",
        };
        self.accepted_with_backoff(cmd, params, &hints).await
    }

    /// [`Self::set_px4_mode`] for a [`Px4Mode`].
    pub async fn set_mode(&self, mode: Px4Mode) -> Result<(), LinkError> {
        self.set_px4_mode(mode.main, mode.sub).await
    }

    /// Land where the vehicle is (MAV_CMD_NAV_LAND; yaw and position NaN = unchanged/current, as
    /// the MAVLink spec and MAVSDK do). PX4 switches to AUTO.LAND; an ArduCopter is switched to
    /// its LAND mode instead ([`super::ardupilot`]).
    pub async fn land(&self) -> Result<(), LinkError> {
        // ArduCopter lands in its LAND mode, which also disarms it once down.
        if self.dialect() == super::Dialect::ArduPilot {
            return self.set_ardupilot_mode(super::ardupilot::mode::LAND).await;
        }
        self.command_accepted(
            MavCmd::MAV_CMD_NAV_LAND,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
            "land refused",
        )
        .await
    }

    /// Ask the vehicle to stream message `msg_id` at `hz` (MAV_CMD_SET_MESSAGE_INTERVAL, param2 =
    /// interval in µs). `hz == 0` disables the message (interval -1); negative or non-finite
    /// rates are refused.
    pub async fn request_message_interval(&self, msg_id: u32, hz: f32) -> Result<(), LinkError> {
        if !hz.is_finite() || hz < 0.0 {
            return Err(LinkError::InvalidArgument {
                link: self.id().clone(),
                reason: format!("message rate {hz} Hz for message {msg_id}"),
            });
        }
        let interval_us = if hz == 0.0 { -1.0 } else { (1e6 / hz).round() };
        self.command_accepted(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [msg_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
            &format!("rate {hz} Hz for message {msg_id} refused"),
        )
        .await
    }

    /// Request the telemetry the service needs: LOCAL_POSITION_NED and ATTITUDE_QUATERNION at
    /// `telemetry_hz`, EXTENDED_SYS_STATE at `extended_sys_state_hz`.
    pub async fn request_telemetry(&self) -> Result<(), LinkError> {
        let s = self.settings().clone();
        self.request_message_interval(px4::msg_id::LOCAL_POSITION_NED, s.telemetry_hz)
            .await?;
        self.request_message_interval(px4::msg_id::ATTITUDE_QUATERNION, s.telemetry_hz)
            .await?;
        self.request_message_interval(px4::msg_id::EXTENDED_SYS_STATE, s.extended_sys_state_hz)
            .await
    }

    /// Total time a command may take before [`LinkError::CommandTimeout`].
    pub fn command_budget(&self) -> Duration {
        let s = self.settings();
        s.command_retry_interval * s.command_attempts.max(1)
    }
}
