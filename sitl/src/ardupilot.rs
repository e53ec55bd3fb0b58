//! The ArduCopter face of a vehicle (`--autopilot ardupilot`, `[sitl] autopilot`, or the
//! vehicle's `[[vehicle]] autopilot`): what differs from the PX4 face of [`crate::vehicle`].
//!
//! ArduCopter conventions copied here (ArduPilot's own `GCS_Mavlink.cpp` and `mode_guided.cpp`):
//! HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, `custom_mode` = the Copter mode number
//! ([`mode`]); MAV_CMD_DO_SET_MODE takes the number in param2 and SET_MODE in `custom_mode`.
//! SET_ATTITUDE_TARGET is obeyed in GUIDED only; its `thrust` is a climb rate (0.5 = hold,
//! 1 = climb at WPNAV_SPEED_UP, 0 = descend at WPNAV_SPEED_DN) unless GUID_OPTIONS bit 3 is set,
//! then normalised thrust. Targets older than GUID_TIMEOUT make the vehicle hold (it stays in
//! GUIDED). MAV_CMD_NAV_TAKEOFF, in GUIDED, armed and on the ground, climbs to param7 m above
//! home by itself. There is no offboard-loss mode change. The parameters the face knows are
//! [`PARAMS`]; PARAM_SET, PARAM_REQUEST_READ and PARAM_REQUEST_LIST answer PARAM_VALUE. What the
//! face does not model is listed in `docs/ardupilot-sitl.md`.

use mavlink::dialects::common::*;
use serde::Deserialize;

use crate::plant::Command;
use crate::vehicle::{Mode, Vehicle};

/// Which autopilot a vehicle plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Face {
    #[default]
    Px4,
    Ardupilot,
}

impl Face {
    /// `--autopilot px4|ardupilot`.
    pub fn parse(s: &str) -> Option<Face> {
        match s {
            "px4" => Some(Face::Px4),
            "ardupilot" => Some(Face::Ardupilot),
            _ => None,
        }
    }

    /// The vehicle's face from its config: its own explicit autopilot, else `fallback`
    /// (`"auto"` asks swarmctl to detect, which tells the SITL nothing).
    pub fn of_vehicle(a: swarm_config::Autopilot, fallback: Face) -> Face {
        match a {
            swarm_config::Autopilot::Ardupilot => Face::Ardupilot,
            swarm_config::Autopilot::Px4 | swarm_config::Autopilot::Auto => fallback,
        }
    }
}

/// ArduCopter flight mode numbers (`custom_mode`).
pub mod mode {
    pub const STABILIZE: u32 = 0;
    pub const ALT_HOLD: u32 = 2;
    pub const AUTO: u32 = 3;
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const RTL: u32 = 6;
    pub const LAND: u32 = 9;
    pub const POSHOLD: u32 = 16;
    pub const BRAKE: u32 = 17;
    pub const GUIDED_NOGPS: u32 = 20;

    /// ArduCopter's name of a mode number.
    pub fn name(n: u32) -> &'static str {
        match n {
            STABILIZE => "STABILIZE",
            ALT_HOLD => "ALT_HOLD",
            AUTO => "AUTO",
            GUIDED => "GUIDED",
            LOITER => "LOITER",
            RTL => "RTL",
            LAND => "LAND",
            POSHOLD => "POSHOLD",
            BRAKE => "BRAKE",
            GUIDED_NOGPS => "GUIDED_NOGPS",
            _ => "MODE?",
        }
    }
}

/// GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust field is thrust, not a climb rate.
pub const GUID_OPTIONS_THRUST: i32 = 8;

/// What GUIDED is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Guided {
    /// Holding position (entered GUIDED, takeoff done, or GUID_TIMEOUT).
    Hold,
    /// Climbing after MAV_CMD_NAV_TAKEOFF.
    Takeoff,
    /// Following SET_ATTITUDE_TARGET.
    Targets,
}

/// The parameters the face knows: name, type, default.
pub const PARAMS: [(&str, MavParamType, f32); 4] = [
    ("GUID_OPTIONS", MavParamType::MAV_PARAM_TYPE_INT32, 0.0),
    ("GUID_TIMEOUT", MavParamType::MAV_PARAM_TYPE_REAL32, 3.0),
    ("WPNAV_SPEED_UP", MavParamType::MAV_PARAM_TYPE_REAL32, 250.0),
    ("WPNAV_SPEED_DN", MavParamType::MAV_PARAM_TYPE_REAL32, 150.0),
];

/// The ArduCopter state of one vehicle.
#[derive(Debug, Clone)]
pub struct ArduState {
    /// The reported mode number.
    pub number: u32,
    pub guided: Guided,
    /// The thrust field of the last attitude target, as sent.
    pub raw_thrust: f64,
    /// GUID_OPTIONS bit 3 when that target arrived (ArduCopter reads it per message).
    pub use_thrust: bool,
    /// Parameter values, in [`PARAMS`] order.
    pub values: [f32; PARAMS.len()],
}

impl ArduState {
    /// At boot: STABILIZE on the ground, LOITER when spawned in the air.
    pub fn new(airborne: bool) -> ArduState {
        ArduState {
            number: if airborne {
                mode::LOITER
            } else {
                mode::STABILIZE
            },
            guided: Guided::Hold,
            raw_thrust: 0.0,
            use_thrust: false,
            values: PARAMS.map(|p| p.2),
        }
    }

    fn index(name: &str) -> Option<usize> {
        PARAMS.iter().position(|p| p.0 == name)
    }

    /// A parameter's value by name.
    pub fn param(&self, name: &str) -> Option<f32> {
        Self::index(name).map(|k| self.values[k])
    }

    pub fn thrust_option(&self) -> bool {
        (self.param("GUID_OPTIONS").unwrap_or(0.0) as i32) & GUID_OPTIONS_THRUST != 0
    }

    pub fn guid_timeout_s(&self) -> f64 {
        self.param("GUID_TIMEOUT").unwrap_or(3.0) as f64
    }

    /// The climb rate (m/s, up) a thrust field in [0, 1] asks for when it is not thrust.
    pub fn climb_rate(&self, thrust: f64) -> f64 {
        let up = self.param("WPNAV_SPEED_UP").unwrap_or(250.0) as f64 / 100.0;
        let dn = self.param("WPNAV_SPEED_DN").unwrap_or(150.0) as f64 / 100.0;
        let t = thrust.clamp(0.0, 1.0);
        if t > 0.5 {
            (t - 0.5) * 2.0 * up
        } else {
            -(0.5 - t) * 2.0 * dn
        }
    }

    fn value_msg(&self, k: usize) -> MavMessage {
        let (name, kind, _) = PARAMS[k];
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: self.values[k],
            param_count: PARAMS.len() as u16,
            param_index: k as u16,
            param_id: name.into(),
            param_type: kind,
        })
    }

    /// PARAM_SET: store (integers rounded) and echo PARAM_VALUE; an unknown name or a
    /// non-finite value gets no answer (`None`), as ArduPilot does.
    pub fn param_set(&mut self, m: &PARAM_SET_DATA) -> Option<MavMessage> {
        let k = Self::index(m.param_id.to_str().ok()?)?;
        if !m.param_value.is_finite() {
            return None;
        }
        self.values[k] = match PARAMS[k].1 {
            MavParamType::MAV_PARAM_TYPE_REAL32 => m.param_value,
            _ => m.param_value.round(),
        };
        Some(self.value_msg(k))
    }

    /// PARAM_REQUEST_READ by name (index −1) or index.
    pub fn param_read(&self, m: &PARAM_REQUEST_READ_DATA) -> Option<MavMessage> {
        let k = if m.param_index < 0 {
            Self::index(m.param_id.to_str().ok()?)?
        } else {
            Some(m.param_index as usize).filter(|&k| k < PARAMS.len())?
        };
        Some(self.value_msg(k))
    }

    /// PARAM_REQUEST_LIST: every parameter.
    pub fn param_list(&self) -> Vec<MavMessage> {
        (0..PARAMS.len()).map(|k| self.value_msg(k)).collect()
    }
}

/// The mode number a face mode reports (GUIDED_NOGPS and BRAKE are set by
/// `Vehicle::ardupilot_set_mode` after it).
pub fn number_of(m: Mode) -> u32 {
    match m {
        Mode::Guided | Mode::Offboard | Mode::Takeoff => mode::GUIDED,
        Mode::Land => mode::LAND,
        Mode::Loiter => mode::LOITER,
        Mode::Posctl => mode::POSHOLD,
    }
}

/// Vertical speed gain of the climb-rate meaning of the thrust field (1/s).
const CLIMB_GAIN: f64 = 3.0;

impl Vehicle {
    /// DO_SET_MODE (param1 base mode with the custom-mode flag, param2 the mode number) or
    /// SET_MODE. Modes the face cannot fly are UNSUPPORTED; ArduCopter refuses to arm in LAND
    /// but switching to it is always allowed.
    pub(crate) fn ardupilot_set_mode(&mut self, base_mode: f32, number: f32) -> MavResult {
        let flag = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32;
        let valid = base_mode.is_finite()
            && (base_mode as u32) & flag != 0
            && number.is_finite()
            && (0.0..=255.0).contains(&number);
        if !valid {
            self.counters.bad_values += 1;
            return MavResult::MAV_RESULT_DENIED;
        }
        let n = number as u32;
        let m = match n {
            mode::GUIDED | mode::GUIDED_NOGPS => Mode::Guided,
            mode::LAND => Mode::Land,
            mode::LOITER | mode::BRAKE => Mode::Loiter,
            _ => {
                self.counters.unsupported += 1;
                return MavResult::MAV_RESULT_UNSUPPORTED;
            }
        };
        // Re-selecting GUIDED keeps what it is doing (ArduCopter does not re-init a mode it
        // is already in).
        if m != self.mode {
            self.enter_mode(m);
        }
        if self.ap.number != n {
            self.ap.number = n;
            self.pending_heartbeat = true;
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// MAV_CMD_NAV_TAKEOFF: in GUIDED, armed and on the ground, climb to `alt` m above home.
    pub(crate) fn guided_takeoff(&mut self, alt: f32) -> MavResult {
        if self.mode != Mode::Guided || !self.armed || !self.plant.is_on_ground() {
            return MavResult::MAV_RESULT_FAILED;
        }
        if !(alt.is_finite() && alt > 0.0 && alt < 1000.0) {
            self.counters.bad_values += 1;
            return MavResult::MAV_RESULT_DENIED;
        }
        self.pc.target = self.plant.state.p;
        self.pc.target.z = self.home.z - alt as f64;
        self.pc.vel_int = nalgebra::Vector3::zeros();
        self.ap.guided = Guided::Takeoff;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// SET_ATTITUDE_TARGET as ArduCopter takes it: GUIDED only, body rates (attitude ignored)
    /// or nothing, thrust not ignored; otherwise GUIDED falls back to holding.
    pub(crate) fn guided_attitude_target(&mut self, t: f64, m: &SET_ATTITUDE_TARGET_DATA) {
        if m.target_system != self.sysid || m.target_component > 1 {
            self.counters.wrong_target += 1;
            return;
        }
        if self.mode != Mode::Guided {
            return;
        }
        type M = AttitudeTargetTypemask;
        let mask = m.type_mask;
        let rate_bits = [
            M::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
            M::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
            M::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        ];
        let ignored = rate_bits.iter().filter(|b| mask.contains(**b)).count();
        if mask.contains(M::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
            || ignored == 1
            || ignored == 2
        {
            self.counters.bad_values += 1;
            self.hold_here();
            return;
        }
        if !mask.contains(M::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) {
            // Attitude quaternions are real ArduCopter input the face does not fly.
            self.counters.unsupported += 1;
            return;
        }
        let raw = [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate];
        let raw = if ignored == 3 { [0.0; 3] } else { raw };
        if raw.iter().any(|x| !x.is_finite()) || !m.thrust.is_finite() {
            self.counters.bad_values += 1;
            return;
        }
        let mut rates = nalgebra::Vector3::zeros();
        for k in 0..3 {
            let lim = self.params.max_rate_radps[k];
            rates[k] = (raw[k] as f64).clamp(-lim, lim);
            if rates[k] != raw[k] as f64 {
                self.counters.clamped += 1;
            }
        }
        self.ap.use_thrust = self.ap.thrust_option();
        self.ap.raw_thrust = m.thrust as f64;
        self.sp = Command {
            rates,
            thrust: (m.thrust as f64).clamp(0.0, 1.0),
        };
        self.ap.guided = Guided::Targets;
        self.last_sp = t;
        self.counters.setpoints += 1;
    }

    fn hold_here(&mut self) {
        self.pc.target = self.plant.state.p;
        self.pc.vel_int = nalgebra::Vector3::zeros();
        self.ap.guided = Guided::Hold;
    }

    /// GUID_TIMEOUT and the end of a takeoff, before GUIDED's command of this step.
    pub(crate) fn guided_progress(&mut self, t: f64) {
        match self.ap.guided {
            Guided::Targets if t - self.last_sp > self.ap.guid_timeout_s() => {
                tracing::info!(
                    sysid = self.sysid,
                    "GUID_TIMEOUT: no attitude target, holding"
                );
                self.hold_here();
            }
            Guided::Takeoff if (self.plant.state.p.z - self.pc.target.z).abs() < 0.15 => {
                self.ap.guided = Guided::Hold;
            }
            _ => {}
        }
    }

    /// GUIDED's command: the attitude target (thrust, or a climb rate flown by a vertical
    /// speed loop), or the position hold / takeoff climb.
    pub(crate) fn guided_command(&mut self, on_ground: bool, dt: f64) -> Command {
        match self.ap.guided {
            Guided::Targets if self.ap.use_thrust => self.sp,
            Guided::Targets => {
                let climb = self.ap.climb_rate(self.ap.raw_thrust);
                if on_ground && climb <= 0.0 {
                    return Command::idle();
                }
                let s = &self.plant.state;
                let cos_tilt = (s.q * nalgebra::Vector3::z()).z.max(0.3);
                let a_up = self.nominal.g + CLIMB_GAIN * (climb + s.v.z);
                let thrust = self.nominal.mass * a_up / cos_tilt / self.nominal.max_thrust_n;
                Command {
                    rates: self.sp.rates,
                    thrust: thrust.clamp(0.0, 1.0),
                }
            }
            Guided::Hold if on_ground && self.pc.target.z >= self.plant.params.ground_z - 0.05 => {
                Command::idle()
            }
            Guided::Hold | Guided::Takeoff => self.pc.run(&self.plant, &self.nominal, None, dt),
        }
    }

    /// PARAM_SET, PARAM_REQUEST_READ, PARAM_REQUEST_LIST for this vehicle.
    pub(crate) fn on_param_message(&mut self, msg: &MavMessage, out: &mut Vec<MavMessage>) {
        let target = match msg {
            MavMessage::PARAM_SET(m) => (m.target_system, m.target_component),
            MavMessage::PARAM_REQUEST_READ(m) => (m.target_system, m.target_component),
            MavMessage::PARAM_REQUEST_LIST(m) => (m.target_system, m.target_component),
            _ => return,
        };
        if (target.0 != self.sysid && target.0 != 0) || target.1 > 1 {
            self.counters.wrong_target += 1;
            return;
        }
        match msg {
            MavMessage::PARAM_SET(m) => match self.ap.param_set(m) {
                Some(v) => out.push(v),
                None => self.counters.unsupported += 1,
            },
            MavMessage::PARAM_REQUEST_READ(m) => match self.ap.param_read(m) {
                Some(v) => out.push(v),
                None => self.counters.unsupported += 1,
            },
            _ => out.extend(self.ap.param_list()),
        }
    }
}

/// The heartbeat fields of an ArduCopter: (autopilot, custom_mode).
pub fn heartbeat_fields(s: &ArduState) -> (MavAutopilot, u32) {
    (MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, s.number)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn climb_rate_meaning_of_the_thrust_field() {
        let s = ArduState::new(false);
        assert_eq!(s.climb_rate(0.5), 0.0);
        assert!((s.climb_rate(1.0) - 2.5).abs() < 1e-9);
        assert!((s.climb_rate(0.0) + 1.5).abs() < 1e-9);
        assert!((s.climb_rate(0.75) - 1.25).abs() < 1e-9);
    }

    #[test]
    fn param_set_rounds_integers_and_echoes() {
        let mut s = ArduState::new(false);
        assert!(!s.thrust_option());
        let m = PARAM_SET_DATA {
            param_value: 8.2,
            target_system: 1,
            target_component: 1,
            param_id: "GUID_OPTIONS".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        };
        let MavMessage::PARAM_VALUE(v) = s.param_set(&m).unwrap() else {
            panic!("no PARAM_VALUE");
        };
        assert_eq!(v.param_value, 8.0);
        assert_eq!(v.param_id.to_str().unwrap(), "GUID_OPTIONS");
        assert!(s.thrust_option());
        let bogus = PARAM_SET_DATA {
            param_id: "NOPE".into(),
            ..m
        };
        assert!(s.param_set(&bogus).is_none());
    }
}
