//! PX4 conventions shared by the link and the service.
//!
//! PX4 packs its flight mode into HEARTBEAT's `custom_mode` as a `px4_custom_mode` union:
//! byte 2 (bits 16-23) is the main mode, byte 3 (bits 24-31) the sub mode (only used by the AUTO
//! modes). `base_mode` carries `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED` whenever `custom_mode` is
//! meaningful and `MAV_MODE_FLAG_SAFETY_ARMED` when armed. MAV_CMD_DO_SET_MODE takes the same
//! numbers: param1 = base mode (custom-mode flag), param2 = main mode, param3 = sub mode.

/// PX4 main modes (`PX4_CUSTOM_MAIN_MODE_*`).
pub mod main_mode {
    pub const MANUAL: u8 = 1;
    pub const ALTCTL: u8 = 2;
    pub const POSCTL: u8 = 3;
    pub const AUTO: u8 = 4;
    pub const ACRO: u8 = 5;
    pub const OFFBOARD: u8 = 6;
    pub const STABILIZED: u8 = 7;
}

/// PX4 AUTO sub modes (`PX4_CUSTOM_SUB_MODE_AUTO_*`), valid with [`main_mode::AUTO`].
pub mod auto_sub_mode {
    pub const READY: u8 = 1;
    pub const TAKEOFF: u8 = 2;
    /// AUTO.LOITER, shown as "Hold" by QGroundControl.
    pub const LOITER: u8 = 3;
    pub const MISSION: u8 = 4;
    pub const RTL: u8 = 5;
    pub const LAND: u8 = 6;
}

/// A PX4 flight mode as (main, sub).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Px4Mode {
    pub main: u8,
    pub sub: u8,
}

impl Px4Mode {
    pub const OFFBOARD: Px4Mode = Px4Mode {
        main: main_mode::OFFBOARD,
        sub: 0,
    };
    pub const POSCTL: Px4Mode = Px4Mode {
        main: main_mode::POSCTL,
        sub: 0,
    };
    pub const HOLD: Px4Mode = Px4Mode {
        main: main_mode::AUTO,
        sub: auto_sub_mode::LOITER,
    };
    pub const LAND: Px4Mode = Px4Mode {
        main: main_mode::AUTO,
        sub: auto_sub_mode::LAND,
    };
    pub const TAKEOFF: Px4Mode = Px4Mode {
        main: main_mode::AUTO,
        sub: auto_sub_mode::TAKEOFF,
    };

    /// Decode HEARTBEAT.custom_mode.
    pub fn from_custom_mode(custom_mode: u32) -> Px4Mode {
        Px4Mode {
            main: ((custom_mode >> 16) & 0xff) as u8,
            sub: ((custom_mode >> 24) & 0xff) as u8,
        }
    }

    /// Encode as HEARTBEAT.custom_mode.
    pub fn to_custom_mode(self) -> u32 {
        ((self.main as u32) << 16) | ((self.sub as u32) << 24)
    }

    /// A short PX4-style name ("OFFBOARD", "AUTO.LAND", ...), for logs.
    pub fn name(self) -> String {
        let main = match self.main {
            main_mode::MANUAL => "MANUAL",
            main_mode::ALTCTL => "ALTCTL",
            main_mode::POSCTL => "POSCTL",
            main_mode::AUTO => "AUTO",
            main_mode::ACRO => "ACRO",
            main_mode::OFFBOARD => "OFFBOARD",
            main_mode::STABILIZED => "STABILIZED",
            other => return format!("MODE({other}.{})", self.sub),
        };
        if self.main != main_mode::AUTO {
            return main.to_string();
        }
        let sub = match self.sub {
            auto_sub_mode::READY => "READY",
            auto_sub_mode::TAKEOFF => "TAKEOFF",
            auto_sub_mode::LOITER => "LOITER",
            auto_sub_mode::MISSION => "MISSION",
            auto_sub_mode::RTL => "RTL",
            auto_sub_mode::LAND => "LAND",
            other => return format!("AUTO.{other}"),
        };
        format!("AUTO.{sub}")
    }
}

impl std::fmt::Display for Px4Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

/// MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm even in flight (PX4 and ArduPilot).
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;

/// PX4's autopilot component id (MAV_COMP_ID_AUTOPILOT1).
pub const AUTOPILOT_COMPID: u8 = 1;

/// Default offboard peer identity of the service: system 250 (not a vehicle id)
/// and component 190 (MAV_COMP_ID_MISSIONPLANNER, the id ground stations and SDKs use).
pub const DEFAULT_OWN_SYSID: u8 = 250;
pub const DEFAULT_OWN_COMPID: u8 = 190;

/// Message ids the link requests (MAV_CMD_SET_MESSAGE_INTERVAL param1).
pub mod msg_id {
    pub const HEARTBEAT: u32 = 0;
    pub const ATTITUDE: u32 = 30;
    pub const ATTITUDE_QUATERNION: u32 = 31;
    pub const LOCAL_POSITION_NED: u32 = 32;
    pub const EXTENDED_SYS_STATE: u32 = 245;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_mode_round_trip_and_px4_values() {
        assert_eq!(Px4Mode::OFFBOARD.to_custom_mode(), 6 << 16);
        assert_eq!(Px4Mode::HOLD.to_custom_mode(), (4 << 16) | (3 << 24));
        assert_eq!(Px4Mode::LAND.to_custom_mode(), 0x0604_0000);
        for m in [
            Px4Mode::OFFBOARD,
            Px4Mode::HOLD,
            Px4Mode::LAND,
            Px4Mode::TAKEOFF,
        ] {
            assert_eq!(Px4Mode::from_custom_mode(m.to_custom_mode()), m);
        }
        assert_eq!(Px4Mode::HOLD.name(), "AUTO.LOITER");
        assert_eq!(Px4Mode::OFFBOARD.name(), "OFFBOARD");
    }
}
