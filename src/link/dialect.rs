//! The one place that decides which autopilot a vehicle is, and what that changes on the wire.
//!
//! `[[vehicle]] autopilot` (the link's [`LinkSettings::autopilot`](super::LinkSettings)) is
//! `"px4"` (the default), `"ardupilot"`, or `"auto"`: the autopilot field of the vehicle's
//! HEARTBEAT then decides (MAV_AUTOPILOT_ARDUPILOTMEGA is ArduPilot, anything else PX4). An
//! explicit setting that the HEARTBEAT contradicts is refused before anything is armed
//! ([`LinkHandle::check_autopilot`]). The law and the setpoints' physics are the same for both;
//! only the MAVLink face differs:
//!
//! | | PX4 | ArduPilot (ArduCopter) |
//! |---|---|---|
//! | mode that takes the setpoints | OFFBOARD (main mode 6) | GUIDED (4) or GUIDED_NOGPS (20) |
//! | before the flight | — | GUID_OPTIONS bit 3 (thrust is thrust), checked in PARAM_VALUE |
//! | take control | DO_SET_MODE OFFBOARD after a 1 s setpoint stream | DO_SET_MODE GUIDED |
//! | take-off | the law's climb on rate + thrust setpoints | the same (positive thrust lifts off in GUIDED) |
//! | land | MAV_CMD_NAV_LAND (AUTO.LAND) | DO_SET_MODE LAND (9), which disarms once down |
//! | silent controller | offboard-loss failsafe (mode change) | GUID_TIMEOUT: hold level, zero climb, stays in GUIDED |
//!
//! Arming (MAV_CMD_COMPONENT_ARM_DISARM, force 21196) and the telemetry requests
//! (MAV_CMD_SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED, ATTITUDE_QUATERNION and
//! EXTENDED_SYS_STATE) are the same.

use mavlink::dialects::common::MavAutopilot;

use super::error::LinkError;
use super::{ardupilot, px4, LinkHandle, Px4Mode};
use crate::config::Autopilot;

/// The MAVLink face of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dialect {
    Px4,
    ArduPilot,
}

impl Dialect {
    /// What a HEARTBEAT's autopilot field says.
    pub fn of_heartbeat(autopilot: MavAutopilot) -> Dialect {
        match autopilot {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Dialect::ArduPilot,
            _ => Dialect::Px4,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Dialect::Px4 => "PX4",
            Dialect::ArduPilot => "ArduPilot",
        }
    }

    /// The HEARTBEAT's `custom_mode` is the mode that takes our setpoints.
    pub fn takes_setpoints(self, custom_mode: u32) -> bool {
        match self {
            Dialect::Px4 => Px4Mode::from_custom_mode(custom_mode).main == px4::main_mode::OFFBOARD,
            Dialect::ArduPilot => ardupilot::takes_attitude_targets(custom_mode),
        }
    }

    /// The name of a `custom_mode`, for logs.
    pub fn mode_name(self, custom_mode: u32) -> String {
        match self {
            Dialect::Px4 => Px4Mode::from_custom_mode(custom_mode).name(),
            Dialect::ArduPilot => ardupilot::mode_name(custom_mode),
        }
    }

    /// The name of the mode that takes our setpoints.
    pub fn control_mode_name(self) -> &'static str {
        match self {
            Dialect::Px4 => "OFFBOARD",
            Dialect::ArduPilot => "GUIDED",
        }
    }
}

impl LinkHandle {
    /// This vehicle's dialect: the configured one, or with `"auto"` what its latest HEARTBEAT
    /// says (PX4 before any).
    pub fn dialect(&self) -> Dialect {
        match self.settings().autopilot {
            Autopilot::Px4 => Dialect::Px4,
            Autopilot::Ardupilot => Dialect::ArduPilot,
            Autopilot::Auto => self
                .snapshot()
                .heartbeat
                .map_or(Dialect::Px4, |h| Dialect::of_heartbeat(h.autopilot)),
        }
    }

    /// After the first HEARTBEAT: the dialect, or an error if the configured autopilot is not
    /// the one the HEARTBEAT names (PX4 and ArduPilotMega only; any other autopilot is flown
    /// the PX4 way, as before this setting existed).
    pub fn check_autopilot(&self) -> Result<Dialect, LinkError> {
        let configured = self.settings().autopilot;
        let heard = self.snapshot().heartbeat.map(|h| h.autopilot);
        let contradicts = matches!(
            (configured, heard),
            (
                Autopilot::Px4,
                Some(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA)
            ) | (Autopilot::Ardupilot, Some(MavAutopilot::MAV_AUTOPILOT_PX4))
        );
        if contradicts {
            return Err(LinkError::AutopilotMismatch {
                link: self.id().clone(),
                configured: configured.name(),
                heard: format!("{:?}", heard.expect("matched Some")),
            });
        }
        Ok(self.dialect())
    }

    /// What the dialect needs before the flight, once the vehicle is heard: for ArduPilot,
    /// GUID_OPTIONS bit 3 ([`LinkHandle::ensure_thrust_is_thrust`]). Nothing for PX4.
    pub async fn prepare_for_setpoints(&self) -> Result<(), LinkError> {
        match self.dialect() {
            Dialect::Px4 => Ok(()),
            Dialect::ArduPilot => self.ensure_thrust_is_thrust().await,
        }
    }

    /// Switch to the mode that takes our setpoints: OFFBOARD (PX4) or GUIDED (ArduPilot).
    pub async fn take_control(&self) -> Result<(), LinkError> {
        match self.dialect() {
            Dialect::Px4 => self.set_mode(Px4Mode::OFFBOARD).await,
            Dialect::ArduPilot => self.set_ardupilot_mode(ardupilot::mode::GUIDED).await,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_control_mode_of_each_dialect() {
        assert!(Dialect::Px4.takes_setpoints(Px4Mode::OFFBOARD.to_custom_mode()));
        assert!(!Dialect::Px4.takes_setpoints(ardupilot::mode::GUIDED));
        assert!(Dialect::ArduPilot.takes_setpoints(ardupilot::mode::GUIDED));
        assert!(!Dialect::ArduPilot.takes_setpoints(Px4Mode::OFFBOARD.to_custom_mode()));
        assert_eq!(Dialect::ArduPilot.mode_name(9), "LAND");
        assert_eq!(
            Dialect::of_heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA),
            Dialect::ArduPilot
        );
        assert_eq!(
            Dialect::of_heartbeat(MavAutopilot::MAV_AUTOPILOT_GENERIC),
            Dialect::Px4
        );
    }
}
