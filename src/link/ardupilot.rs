//! ArduCopter conventions, and the calls of the link that only ArduPilot needs.
//!
//! ArduPilot sends HEARTBEAT with autopilot MAV_AUTOPILOT_ARDUPILOTMEGA and `custom_mode` = the
//! Copter flight mode number ([`mode`]); `base_mode` carries MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
//! MAV_CMD_DO_SET_MODE takes param1 = that flag and param2 = the mode number. SET_ATTITUDE_TARGET
//! is obeyed in GUIDED (and GUIDED_NOGPS) only, and its `thrust` field is a climb rate (0.5 =
//! hold altitude) unless GUID_OPTIONS bit 3 is set, when it is normalised thrust: swarmctl's
//! setpoints are thrust, so [`LinkHandle::ensure_thrust_is_thrust`] sets that bit (keeping the
//! others) and checks the PARAM_VALUE echo before the vehicle is flown. Parameters travel as
//! float values (an integer parameter's float is its number, not its bytes).

use mavlink::dialects::common::{
    MavCmd, MavMessage, MavModeFlag, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
};
use tokio::sync::broadcast::error::RecvError;

use super::command::Refusals;
use super::error::LinkError;
use super::LinkHandle;

/// ArduCopter flight mode numbers (`custom_mode`).
pub mod mode {
    pub const STABILIZE: u32 = 0;
    pub const ACRO: u32 = 1;
    pub const ALT_HOLD: u32 = 2;
    pub const AUTO: u32 = 3;
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const RTL: u32 = 6;
    pub const CIRCLE: u32 = 7;
    pub const LAND: u32 = 9;
    pub const POSHOLD: u32 = 16;
    pub const BRAKE: u32 = 17;
    pub const SMART_RTL: u32 = 21;
    pub const GUIDED_NOGPS: u32 = 20;
}

/// ArduCopter's name of a mode number, for logs.
pub fn mode_name(n: u32) -> String {
    let name = match n {
        mode::STABILIZE => "STABILIZE",
        mode::ACRO => "ACRO",
        mode::ALT_HOLD => "ALT_HOLD",
        mode::AUTO => "AUTO",
        mode::GUIDED => "GUIDED",
        mode::LOITER => "LOITER",
        mode::RTL => "RTL",
        mode::CIRCLE => "CIRCLE",
        mode::LAND => "LAND",
        mode::POSHOLD => "POSHOLD",
        mode::BRAKE => "BRAKE",
        mode::SMART_RTL => "SMART_RTL",
        mode::GUIDED_NOGPS => "GUIDED_NOGPS",
        other => return format!("MODE({other})"),
    };
    name.to_string()
}

/// The modes in which ArduCopter takes SET_ATTITUDE_TARGET.
pub fn takes_attitude_targets(custom_mode: u32) -> bool {
    custom_mode == mode::GUIDED || custom_mode == mode::GUIDED_NOGPS
}

/// The parameter whose bit 3 makes SET_ATTITUDE_TARGET's thrust field thrust.
pub const GUID_OPTIONS: &str = "GUID_OPTIONS";
/// GUID_OPTIONS bit 3 ("SetAttitudeTarget interprets Thrust As Thrust").
pub const GUID_OPTIONS_THRUST: i32 = 8;

/// A PARAM_VALUE from the vehicle, as the receiver passes it on.
#[derive(Debug, Clone)]
pub(crate) struct ParamValue {
    pub name: String,
    pub value: f32,
}

impl ParamValue {
    pub(crate) fn of(m: &MavMessage) -> Option<ParamValue> {
        let MavMessage::PARAM_VALUE(p) = m else {
            return None;
        };
        let name = p.param_id.to_str().ok()?.trim_end_matches('\0').to_string();
        Some(ParamValue {
            name,
            value: p.param_value,
        })
    }
}

impl LinkHandle {
    /// A parameter's value (PARAM_REQUEST_READ by name, sent again every
    /// `command_retry_interval` until its PARAM_VALUE arrives, `command_attempts` times).
    pub async fn param_read(&self, name: &str) -> Result<f32, LinkError> {
        let msg = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.id().sysid,
            target_component: self.settings().vehicle_compid,
            param_id: name.into(),
        });
        self.param_exchange(&msg, name).await
    }

    /// Set a parameter (PARAM_SET, sent again until the PARAM_VALUE echo arrives); returns the
    /// value the vehicle echoed, which the caller must check.
    pub async fn param_set(
        &self,
        name: &str,
        value: f32,
        kind: MavParamType,
    ) -> Result<f32, LinkError> {
        let msg = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: self.id().sysid,
            target_component: self.settings().vehicle_compid,
            param_id: name.into(),
            param_type: kind,
        });
        self.param_exchange(&msg, name).await
    }

    async fn param_exchange(&self, msg: &MavMessage, name: &str) -> Result<f32, LinkError> {
        let inner = &self.inner;
        let settings = &inner.shared.settings;
        let _serial = inner.command_lock.lock().await;
        let mut values = inner.params.subscribe();
        let attempts = settings.command_attempts.max(1);
        for _ in 0..attempts {
            if self.is_closed() {
                return Err(LinkError::Closed {
                    link: self.id().clone(),
                });
            }
            inner.shared.send(msg);
            let deadline = tokio::time::Instant::now() + settings.command_retry_interval;
            loop {
                match tokio::time::timeout_at(deadline, values.recv()).await {
                    Err(_) => break,
                    Ok(Ok(v)) if v.name == name => return Ok(v.value),
                    Ok(Ok(_)) | Ok(Err(RecvError::Lagged(_))) => continue,
                    Ok(Err(RecvError::Closed)) => {
                        return Err(LinkError::Closed {
                            link: self.id().clone(),
                        })
                    }
                }
            }
        }
        Err(LinkError::Param {
            link: self.id().clone(),
            param: name.to_string(),
            reason: format!(
                "no PARAM_VALUE after {attempts} request(s) (an autopilot without this \
                 parameter, or a lossy link)"
            ),
        })
    }

    /// Make ArduCopter read SET_ATTITUDE_TARGET's thrust as thrust: GUID_OPTIONS bit 3 set (the
    /// other bits kept), checked in the vehicle's own answer. A vehicle that does not end with the
    /// bit set is refused: flying it would turn every thrust setpoint into a climb rate.
    pub async fn ensure_thrust_is_thrust(&self) -> Result<(), LinkError> {
        let now = self.param_read(GUID_OPTIONS).await?;
        if (now as i32) & GUID_OPTIONS_THRUST != 0 {
            tracing::info!(link = %self.id(), guid_options = now, "GUID_OPTIONS already selects thrust");
            return Ok(());
        }
        let want = ((now as i32) | GUID_OPTIONS_THRUST) as f32;
        let echo = self
            .param_set(GUID_OPTIONS, want, MavParamType::MAV_PARAM_TYPE_INT32)
            .await?;
        if (echo as i32) & GUID_OPTIONS_THRUST == 0 {
            return Err(LinkError::Param {
                link: self.id().clone(),
                param: GUID_OPTIONS.to_string(),
                reason: format!(
                    "set to {want} but the vehicle answered {echo}: without bit 3 (8) ArduCopter \
                     reads the thrust setpoint as a climb rate; set GUID_OPTIONS = 8 on it; not \
                     flying it"
                ),
            });
        }
        tracing::info!(link = %self.id(), from = now, to = echo, "GUID_OPTIONS set: SET_ATTITUDE_TARGET thrust is thrust");
        Ok(())
    }

    /// Switch an ArduCopter to mode `number` (MAV_CMD_DO_SET_MODE, param1 = the custom-mode
    /// flag, param2 = the number). GUIDED is tried again while TEMPORARILY_REJECTED, as arming
    /// is.
    pub async fn set_ardupilot_mode(&self, number: u32) -> Result<(), LinkError> {
        let cmd = MavCmd::MAV_CMD_DO_SET_MODE;
        let flag = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        let params = [flag, number as f32, 0.0, 0.0, 0.0, 0.0, 0.0];
        if number != mode::GUIDED {
            let hint = format!("mode {} refused", mode_name(number));
            return self.command_accepted(cmd, params, &hint).await;
        }
        let hints = Refusals {
            action: "GUIDED",
            still_busy: "GUIDED still temporarily rejected, giving up",
            denied: "GUIDED refused (denied); not retrying",
            other: "GUIDED refused: ArduCopter enters GUIDED only with a position estimate \
                    (EKF origin, GPS or another source); not retrying",
        };
        self.accepted_with_backoff(cmd, params, &hints).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::PARAM_VALUE_DATA;

    #[test]
    fn mode_numbers_and_names() {
        assert_eq!(mode_name(mode::GUIDED), "GUIDED");
        assert_eq!(mode_name(20), "GUIDED_NOGPS");
        assert_eq!(mode_name(99), "MODE(99)");
        assert!(takes_attitude_targets(4) && takes_attitude_targets(20));
        assert!(!takes_attitude_targets(mode::LAND));
    }

    #[test]
    fn a_param_value_keeps_its_name_without_padding() {
        let m = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: 8.0,
            param_id: "GUID_OPTIONS".into(),
            ..Default::default()
        });
        let v = ParamValue::of(&m).unwrap();
        assert_eq!((v.name.as_str(), v.value), ("GUID_OPTIONS", 8.0));
    }
}
