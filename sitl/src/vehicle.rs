//! One emulated vehicle: the plant plus a PX4-like commander and MAVLink face, driven by an
//! explicit simulation time `t` (s since boot) so it can be tested without a wall clock or sockets.
//!
//! - [`Vehicle::handle`] applies one decoded incoming message and returns the replies
//!   (COMMAND_ACK, requested messages, an immediate HEARTBEAT after a mode or arming change).
//! - [`Vehicle::step`] runs the commander (offboard-loss failsafe, takeoff/land progress,
//!   auto-disarm), the mode's controller and one physics step.
//! - [`Vehicle::telemetry`] returns the streamed messages due at `t`.
//!
//! PX4 conventions copied here: custom_mode = main mode << 16 | sub mode << 24; OFFBOARD (6)
//! needs a setpoint stream > 2 Hz over the last second; in OFFBOARD a silence longer than
//! COM_OF_LOSS_T triggers the failsafe Position hold (POSCTL, 3), then AUTO.LAND (4/6), then
//! disarm on the ground (COM_DISARM_LAND); arming is refused (TEMPORARILY_REJECTED) while a
//! failsafe is active or while OFFBOARD is selected without a setpoint stream; disarm in the air
//! needs the force magic 21196. Local positions are reported in the swarm's common frame in NED
//! (the config's ENU points converted), not relative to each vehicle's boot point.

use std::collections::VecDeque;

use mavlink::dialects::common::*;
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::ardupilot::{self, ArduState, Face, Guided};
use crate::options::{Noise, Physics, SitlParams, SpawnKind, VehicleSpec};
use crate::plant::{default_max_torque, Command, Plant, PlantParams};

/// PX4 main modes and AUTO sub modes used here.
pub mod px4 {
    pub const MAIN_POSCTL: u8 = 3;
    pub const MAIN_AUTO: u8 = 4;
    pub const MAIN_OFFBOARD: u8 = 6;
    pub const SUB_TAKEOFF: u8 = 2;
    pub const SUB_LOITER: u8 = 3;
    pub const SUB_LAND: u8 = 6;
    /// MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm.
    pub const FORCE_MAGIC: f32 = 21196.0;

    /// PX4 custom_mode for a main/sub mode.
    pub fn custom_mode(main: u8, sub: u8) -> u32 {
        ((main as u32) << 16) | ((sub as u32) << 24)
    }
}

/// Flight modes this SITL implements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Offboard,
    /// Position mode (failsafe action of an offboard loss).
    Posctl,
    /// AUTO.LOITER (HOLD).
    Loiter,
    /// AUTO.TAKEOFF.
    Takeoff,
    /// AUTO.LAND (ArduCopter LAND).
    Land,
    /// ArduCopter GUIDED (or GUIDED_NOGPS): what it does is [`Vehicle::guided`].
    Guided,
}

impl Mode {
    pub fn from_px4(main: u8, sub: u8) -> Option<Mode> {
        use px4::*;
        match (main, sub) {
            (MAIN_OFFBOARD, _) => Some(Mode::Offboard),
            (MAIN_POSCTL, _) => Some(Mode::Posctl),
            (MAIN_AUTO, SUB_LOITER) => Some(Mode::Loiter),
            (MAIN_AUTO, SUB_TAKEOFF) => Some(Mode::Takeoff),
            (MAIN_AUTO, SUB_LAND) => Some(Mode::Land),
            _ => None,
        }
    }
    pub fn px4(self) -> (u8, u8) {
        use px4::*;
        match self {
            Mode::Offboard => (MAIN_OFFBOARD, 0),
            Mode::Posctl => (MAIN_POSCTL, 0),
            Mode::Loiter => (MAIN_AUTO, SUB_LOITER),
            Mode::Takeoff => (MAIN_AUTO, SUB_TAKEOFF),
            Mode::Land => (MAIN_AUTO, SUB_LAND),
            // Not a PX4 mode: only the ArduPilot face enters it.
            Mode::Guided => (0, 0),
        }
    }
    pub fn custom_mode(self) -> u32 {
        let (m, s) = self.px4();
        px4::custom_mode(m, s)
    }
    pub fn name(self) -> &'static str {
        match self {
            Mode::Offboard => "OFFBOARD",
            Mode::Posctl => "POSCTL",
            Mode::Loiter => "AUTO.LOITER",
            Mode::Takeoff => "AUTO.TAKEOFF",
            Mode::Land => "AUTO.LAND",
            Mode::Guided => "GUIDED",
        }
    }
}

/// Failsafe progress after an offboard loss.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Failsafe {
    None,
    /// Position hold until `until`.
    Hold {
        until: f64,
    },
    /// Landing, then disarm.
    Land,
}

/// Counters of rejected or repaired input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Datagrams holding no valid MAVLink frame (garbage, truncated, bad CRC, unknown ids).
    pub bad_datagrams: u64,
    /// Frames that failed to parse (reported by the reader).
    pub parse_errors: u64,
    /// Messages for another system or component.
    pub wrong_target: u64,
    /// Setpoints or commands with NaN/inf or out-of-range values (ignored).
    pub bad_values: u64,
    /// Setpoints whose rates were clamped to the limits.
    pub clamped: u64,
    /// Unsupported commands, modes or setpoint types.
    pub unsupported: u64,
    /// Valid setpoints received.
    pub setpoints: u64,
    /// Commands answered.
    pub commands: u64,
    /// Datagrams dropped by the emulated packet loss or a full inbox.
    pub dropped_rx: u64,
    /// With signing: unsigned frames refused.
    pub unsigned: u64,
    /// With signing: frames signed with another key (or corrupted) refused.
    pub bad_signature: u64,
    /// With signing: correctly signed frames with an old timestamp (re-sent) refused.
    pub replayed: u64,
}

impl Counters {
    /// Everything that was bad input.
    pub fn bad_total(&self) -> u64 {
        self.bad_datagrams + self.parse_errors + self.wrong_target + self.bad_values
    }

    /// Frames refused by signing.
    pub fn signing_refused(&self) -> u64 {
        self.unsigned + self.bad_signature + self.replayed
    }
}

/// Telemetry stream ids (HEARTBEAT, SYS_STATUS, ATTITUDE, ATTITUDE_QUATERNION,
/// LOCAL_POSITION_NED, EXTENDED_SYS_STATE).
pub const STREAM_IDS: [u32; 6] = [0, 1, 30, 31, 32, 245];
const ID_AUTOPILOT_VERSION: u32 = 148;
const ID_HOME_POSITION: u32 = 242;

#[derive(Debug, Clone, Copy)]
struct Stream {
    id: u32,
    default_interval: f64,
    /// None = disabled.
    interval: Option<f64>,
    next_due: f64,
}

/// The small PX4-like position/velocity/attitude controller of HOLD, TAKEOFF, LAND and failsafe.
#[derive(Debug, Clone)]
pub(crate) struct PosCtl {
    pub(crate) target: Vector3<f64>,
    pub(crate) yaw: f64,
    pub(crate) vel_int: Vector3<f64>,
}

const POS_P: [f64; 3] = [0.95, 0.95, 1.0];
const VEL_P: [f64; 3] = [1.8, 1.8, 4.0];
const VEL_I: [f64; 3] = [0.4, 0.4, 2.0];
const VEL_MAX_XY: f64 = 3.0;
const VEL_MAX_UP: f64 = 3.0;
const VEL_MAX_DN: f64 = 1.0;
const TILT_MAX: f64 = 35.0 * std::f64::consts::PI / 180.0;
const ATT_P: [f64; 3] = [6.5, 6.5, 2.8];
const POSCTL_RATE_MAX: [f64; 3] = [3.5, 3.5, 1.5];
const THR_MIN: f64 = 0.08;

impl PosCtl {
    /// Thrust vector control towards `target` (or descending at `land_vz`), PX4 cascade:
    /// P on position → PI on velocity → tilt-limited thrust vector → quaternion attitude P → rates.
    pub(crate) fn run(
        &mut self,
        pl: &Plant,
        nominal: &Physics,
        land_vz: Option<f64>,
        dt: f64,
    ) -> Command {
        let s = &pl.state;
        let e3 = Vector3::z();
        let mut v_sp = Vector3::zeros();
        for k in 0..3 {
            v_sp[k] = POS_P[k] * (self.target[k] - s.p[k]);
        }
        let xy = (v_sp.x * v_sp.x + v_sp.y * v_sp.y).sqrt();
        if xy > VEL_MAX_XY {
            v_sp.x *= VEL_MAX_XY / xy;
            v_sp.y *= VEL_MAX_XY / xy;
        }
        v_sp.z = match land_vz {
            Some(vz) => vz,
            None => v_sp.z.clamp(-VEL_MAX_UP, VEL_MAX_DN),
        };
        let mut a_sp = Vector3::zeros();
        for k in 0..3 {
            let e = v_sp[k] - s.v[k];
            self.vel_int[k] = (self.vel_int[k] + VEL_I[k] * e * dt).clamp(-4.0, 4.0);
            a_sp[k] = VEL_P[k] * e + self.vel_int[k];
        }
        // Thrust force m (a − g e3) (NED), its direction is −z_B.
        let mut f = nominal.mass * (a_sp - nominal.g * e3);
        // Tilt limit: keep the angle between −f and e3... i.e. between thrust and "up" ≤ TILT_MAX.
        let up = -f.z;
        let horiz = (f.x * f.x + f.y * f.y).sqrt();
        let up = up.max(0.1 * nominal.mass * nominal.g);
        if horiz > up * TILT_MAX.tan() {
            let scale = up * TILT_MAX.tan() / horiz;
            f.x *= scale;
            f.y *= scale;
        }
        f.z = -up;
        let z_b = -f.normalize();
        let x_c = Vector3::new(self.yaw.cos(), self.yaw.sin(), 0.0);
        let y_b = z_b.cross(&x_c).normalize();
        let x_b = y_b.cross(&z_b);
        let r_des = Rotation3::from_basis_unchecked(&[x_b, y_b, z_b]);
        let q_des = UnitQuaternion::from_rotation_matrix(&r_des);
        let q_err = s.q.inverse() * q_des;
        let sign = if q_err.w >= 0.0 { 1.0 } else { -1.0 };
        let mut rates = Vector3::zeros();
        for k in 0..3 {
            rates[k] = (2.0 * ATT_P[k] * sign * q_err.imag()[k])
                .clamp(-POSCTL_RATE_MAX[k], POSCTL_RATE_MAX[k]);
        }
        // Project onto the current thrust axis (PX4 does the same).
        let body_up = -(s.q * e3);
        let thrust = (f.dot(&body_up) / nominal.max_thrust_n).clamp(THR_MIN, 1.0);
        Command { rates, thrust }
    }
}

/// Standard normal sample (Box–Muller).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// One emulated PX4 vehicle.
pub struct Vehicle {
    pub sysid: u8,
    pub(crate) params: SitlParams,
    pub plant: Plant,
    pub(crate) nominal: Physics,
    pub(crate) home: Vector3<f64>,
    /// `[origin]`: global-frame telemetry ([`crate::global`]).
    origin: Option<swarm_config::Origin>,
    pub(crate) armed: bool,
    pub(crate) mode: Mode,
    failsafe: Failsafe,
    pub(crate) sp: Command,
    sp_times: VecDeque<f64>,
    pub(crate) last_sp: f64,
    pub(crate) pc: PosCtl,
    touchdown_at: Option<f64>,
    pub counters: Counters,
    streams: Vec<Stream>,
    noise_rng: ChaCha8Rng,
    gust_rng: ChaCha8Rng,
    gust: Vector3<f64>,
    pub(crate) pending_heartbeat: bool,
    /// The autopilot this vehicle plays.
    pub face: Face,
    /// Its ArduCopter state (used by the ArduPilot face only).
    pub(crate) ap: ArduState,
}

impl Vehicle {
    /// Build a vehicle; `index` seeds its random processes together with `params.seed`.
    pub fn new(spec: &VehicleSpec, params: &SitlParams, index: usize) -> Self {
        let ph = spec.physics;
        let mut pp = PlantParams::with_physics(
            ph.mass * params.mass_scale,
            ph.inertia.map(|i| i * params.inertia_scale),
            ph.g,
            ph.max_thrust_n,
        );
        pp.motor_tau_s = params.motor_tau_s;
        pp.rate_kp = params.rate_kp;
        pp.rate_ki = params.rate_ki;
        pp.rate_kd = params.rate_kd;
        pp.rate_ff = params.rate_ff;
        pp.rate_i_limit = params.rate_i_limit;
        pp.max_torque_nm = params
            .max_torque_nm
            .unwrap_or_else(|| default_max_torque(ph.max_thrust_n));
        let (plant, armed) = match params.spawn {
            SpawnKind::Ground => (Plant::on_ground(pp, spec.spawn_ned), false),
            SpawnKind::Airborne => (Plant::airborne(pp, spec.start_ned, spec.spawn_ned.z), true),
        };
        let telem = 1.0 / params.telemetry_hz;
        let with_origin = spec
            .origin
            .map_or(&[][..], |_| &crate::global::GLOBAL_STREAMS[..]);
        let streams = STREAM_IDS
            .iter()
            .map(|&id| (id, if id == 0 { 1.0 } else { telem }))
            .chain(
                with_origin
                    .iter()
                    .map(|&(id, iv)| (id, iv.unwrap_or(telem))),
            )
            .map(|(id, d)| Stream {
                id,
                default_interval: d,
                interval: Some(d),
                next_due: 0.0,
            })
            .collect();
        let seed = params.seed ^ ((index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let start = plant.state.p;
        Vehicle {
            sysid: spec.sysid,
            params: params.clone(),
            plant,
            nominal: ph,
            home: spec.spawn_ned,
            origin: spec.origin,
            armed,
            mode: Mode::Loiter,
            failsafe: Failsafe::None,
            sp: Command::idle(),
            sp_times: VecDeque::new(),
            last_sp: f64::NEG_INFINITY,
            pc: PosCtl {
                target: start,
                yaw: 0.0,
                vel_int: Vector3::zeros(),
            },
            touchdown_at: None,
            counters: Counters::default(),
            streams,
            noise_rng: ChaCha8Rng::seed_from_u64(seed),
            gust_rng: ChaCha8Rng::seed_from_u64(seed ^ 0xA5A5_A5A5),
            gust: Vector3::zeros(),
            pending_heartbeat: false,
            face: spec.autopilot,
            ap: ArduState::new(params.spawn == SpawnKind::Airborne),
        }
    }

    pub fn armed(&self) -> bool {
        self.armed
    }
    pub fn mode(&self) -> Mode {
        self.mode
    }
    /// The mode's name as this vehicle's autopilot calls it.
    pub fn mode_name(&self) -> &'static str {
        match self.face {
            Face::Px4 => self.mode.name(),
            Face::Ardupilot => ardupilot::mode::name(self.ap.number),
        }
    }
    /// What GUIDED is doing (ArduPilot face).
    pub fn guided(&self) -> Guided {
        self.ap.guided
    }
    /// An ArduCopter parameter's value (ArduPilot face).
    pub fn param(&self, name: &str) -> Option<f32> {
        self.ap.param(name)
    }
    pub fn failsafe(&self) -> Failsafe {
        self.failsafe
    }
    /// The current rate/thrust setpoint (last valid SET_ATTITUDE_TARGET).
    pub fn setpoint(&self) -> Command {
        self.sp
    }

    /// PX4's "offboard signal present": setpoints at > 2 Hz over the whole last second.
    pub fn offboard_signal_ok(&self, t: f64) -> bool {
        if t - self.last_sp > self.params.offboard_loss_timeout_s.min(0.5) {
            return false;
        }
        // Need a setpoint at or before t − 1 and no gap ≥ 0.5 s since.
        let mut prev: Option<f64> = None;
        let mut covered = false;
        for &ts in &self.sp_times {
            if ts <= t - 1.0 {
                covered = true;
                prev = Some(ts);
                continue;
            }
            if let Some(p) = prev {
                if ts - p >= 0.5 {
                    return false;
                }
            }
            prev = Some(ts);
        }
        covered
    }

    pub(crate) fn enter_mode(&mut self, mode: Mode) {
        let s = self.plant.state;
        match mode {
            Mode::Posctl | Mode::Loiter => self.pc.target = s.p,
            Mode::Land => self.pc.target = s.p,
            Mode::Takeoff => {
                self.pc.target = s.p;
                self.pc.target.z = self.plant.params.ground_z - self.params.takeoff_alt_m;
            }
            Mode::Offboard => {}
            Mode::Guided => {
                self.pc.target = s.p;
                self.ap.guided = Guided::Hold;
            }
        }
        self.pc.yaw = s.q.euler_angles().2;
        if mode != self.mode {
            self.pending_heartbeat = true;
        }
        self.mode = mode;
        self.ap.number = ardupilot::number_of(mode);
    }

    /// Request a mode change; `Err(result)` carries the refusal.
    pub fn set_mode(&mut self, t: f64, mode: Mode) -> Result<(), MavResult> {
        match mode {
            Mode::Offboard if !self.offboard_signal_ok(t) => {
                return Err(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
            }
            Mode::Takeoff if !self.armed => return Err(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
            _ => {}
        }
        self.failsafe = Failsafe::None;
        self.enter_mode(mode);
        Ok(())
    }

    fn arm(&mut self, t: f64) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if self.failsafe != Failsafe::None
            || (self.mode == Mode::Offboard && !self.offboard_signal_ok(t))
        {
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.armed = true;
        self.touchdown_at = None;
        self.pc.vel_int = Vector3::zeros();
        if matches!(self.mode, Mode::Posctl | Mode::Loiter | Mode::Land) {
            self.pc.target = self.plant.state.p;
        }
        self.pending_heartbeat = true;
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self, force: bool) -> MavResult {
        if !self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.plant.is_on_ground() {
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.armed = false;
        self.pending_heartbeat = true;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// Commander + controller + one physics step of `dt` ending at `t + dt`.
    pub fn step(&mut self, t: f64, dt: f64) {
        // Offboard loss → failsafe (armed only, as PX4).
        if self.mode == Mode::Offboard
            && self.armed
            && t - self.last_sp > self.params.offboard_loss_timeout_s
        {
            self.enter_mode(Mode::Posctl);
            self.failsafe = Failsafe::Hold {
                until: t + self.params.failsafe_hold_s,
            };
        }
        if let Failsafe::Hold { until } = self.failsafe {
            if t >= until {
                self.enter_mode(Mode::Land);
                self.failsafe = Failsafe::Land;
            }
        }
        if self.mode == Mode::Guided {
            self.guided_progress(t);
        }
        let on_ground = self.plant.is_on_ground();
        if self.mode == Mode::Takeoff && (self.plant.state.p.z - self.pc.target.z).abs() < 0.15 {
            let target = self.pc.target;
            self.enter_mode(Mode::Loiter);
            self.pc.target = target;
        }
        if self.armed && self.mode == Mode::Land && on_ground {
            let td = *self.touchdown_at.get_or_insert(t);
            if t - td >= self.params.auto_disarm_s {
                self.armed = false;
                self.failsafe = Failsafe::None;
                self.touchdown_at = None;
                self.pending_heartbeat = true;
            }
        }
        let cmd = if !self.armed {
            self.pc.vel_int = Vector3::zeros();
            Command::idle()
        } else {
            match self.mode {
                Mode::Offboard => self.sp,
                Mode::Posctl | Mode::Loiter
                    if on_ground && self.pc.target.z >= self.plant.params.ground_z - 0.05 =>
                {
                    Command::idle()
                }
                Mode::Land if on_ground => Command::idle(),
                Mode::Guided => self.guided_command(on_ground, dt),
                Mode::Posctl | Mode::Loiter | Mode::Takeoff => {
                    self.pc.run(&self.plant, &self.nominal, None, dt)
                }
                Mode::Land => self.pc.run(
                    &self.plant,
                    &self.nominal,
                    Some(self.params.land_speed_mps),
                    dt,
                ),
            }
        };
        // Wind and gusts (force, NED).
        let mut f_ext = Vector3::from(self.params.wind);
        if let Some(g) = self.params.gust {
            let a = dt / g.tau_s;
            let b = g.std_n * (2.0 * a).sqrt();
            for k in 0..3 {
                self.gust[k] += -a * self.gust[k] + b * gauss(&mut self.gust_rng);
            }
            f_ext += self.gust;
        }
        self.plant.step(&cmd, &f_ext, dt);
    }

    /// Apply one incoming message; returns the replies to send. (SET_MODE and
    /// REQUEST_AUTOPILOT_CAPABILITIES are deprecated in MAVLink but still sent by SDKs.)
    #[allow(deprecated)]
    pub fn handle(&mut self, t: f64, msg: &MavMessage) -> Vec<MavMessage> {
        let mut out = Vec::new();
        match msg {
            MavMessage::SET_ATTITUDE_TARGET(m) if self.face == Face::Ardupilot => {
                self.guided_attitude_target(t, m)
            }
            MavMessage::SET_ATTITUDE_TARGET(m) => self.on_attitude_target(t, m),
            MavMessage::PARAM_SET(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_REQUEST_LIST(_)
                if self.face == Face::Ardupilot =>
            {
                self.on_param_message(msg, &mut out)
            }
            MavMessage::COMMAND_LONG(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.on_command(
                    t,
                    c.command,
                    p,
                    c.target_system,
                    c.target_component,
                    &mut out,
                );
            }
            MavMessage::COMMAND_INT(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.on_command(
                    t,
                    c.command,
                    p,
                    c.target_system,
                    c.target_component,
                    &mut out,
                );
            }
            MavMessage::SET_MODE(m) => {
                if m.target_system != self.sysid {
                    self.counters.wrong_target += 1;
                    return out;
                }
                let r = match self.face {
                    Face::Px4 => self.do_set_mode(t, m.base_mode.bits() as f32, m.custom_mode),
                    Face::Ardupilot => {
                        self.ardupilot_set_mode(m.base_mode.bits() as f32, m.custom_mode as f32)
                    }
                };
                self.ack(MavCmd::MAV_CMD_DO_SET_MODE, r, &mut out);
            }
            _ => {}
        }
        if self.pending_heartbeat {
            self.pending_heartbeat = false;
            out.push(self.heartbeat());
        }
        out
    }

    fn on_attitude_target(&mut self, t: f64, m: &SET_ATTITUDE_TARGET_DATA) {
        if m.target_system != self.sysid || m.target_component > 1 {
            self.counters.wrong_target += 1;
            return;
        }
        let mask = m.type_mask;
        if !mask.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) {
            self.counters.unsupported += 1;
            return;
        }
        let pick = |bit: AttitudeTargetTypemask, v: f32| if mask.contains(bit) { 0.0 } else { v };
        let raw = [
            pick(
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                m.body_roll_rate,
            ),
            pick(
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                m.body_pitch_rate,
            ),
            pick(
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                m.body_yaw_rate,
            ),
        ];
        let keep_thrust =
            mask.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE);
        if raw.iter().any(|x| !x.is_finite()) || (!keep_thrust && !m.thrust.is_finite()) {
            self.counters.bad_values += 1;
            return;
        }
        let thrust = if keep_thrust {
            self.sp.thrust
        } else {
            if !(0.0..=1.0).contains(&m.thrust) {
                self.counters.bad_values += 1;
                return;
            }
            m.thrust as f64
        };
        let mut rates = Vector3::zeros();
        let mut clamped = false;
        for k in 0..3 {
            let lim = self.params.max_rate_radps[k];
            let v = raw[k] as f64;
            rates[k] = v.clamp(-lim, lim);
            clamped |= rates[k] != v;
        }
        if clamped {
            self.counters.clamped += 1;
        }
        self.sp = Command { rates, thrust };
        self.counters.setpoints += 1;
        self.last_sp = t;
        self.sp_times.push_back(t);
        while self.sp_times.len() > 2 && self.sp_times[1] <= t - 1.0 {
            self.sp_times.pop_front();
        }
        while self.sp_times.len() > 4000 {
            self.sp_times.pop_front();
        }
    }

    fn do_set_mode(&mut self, t: f64, base_mode: f32, custom_mode: u32) -> MavResult {
        if !base_mode.is_finite()
            || (base_mode as u32) & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32
                == 0
        {
            self.counters.bad_values += 1;
            return MavResult::MAV_RESULT_DENIED;
        }
        let main = ((custom_mode >> 16) & 0xff) as u8;
        let sub = ((custom_mode >> 24) & 0xff) as u8;
        match Mode::from_px4(main, sub) {
            None => {
                self.counters.unsupported += 1;
                MavResult::MAV_RESULT_UNSUPPORTED
            }
            Some(m) => match self.set_mode(t, m) {
                Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
        }
    }

    fn ack(&mut self, command: MavCmd, result: MavResult, out: &mut Vec<MavMessage>) {
        self.counters.commands += 1;
        out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
        }));
    }

    #[allow(deprecated)]
    fn on_command(
        &mut self,
        t: f64,
        cmd: MavCmd,
        p: [f32; 7],
        target_system: u8,
        target_component: u8,
        out: &mut Vec<MavMessage>,
    ) {
        if (target_system != self.sysid && target_system != 0) || target_component > 1 {
            self.counters.wrong_target += 1;
            return;
        }
        let mut extra: Option<MavMessage> = None;
        let result = match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if p[0] == 1.0 {
                    self.arm(t)
                } else if p[0] == 0.0 {
                    self.disarm(p[1] == px4::FORCE_MAGIC)
                } else {
                    self.counters.bad_values += 1;
                    MavResult::MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE if self.face == Face::Ardupilot => {
                self.ardupilot_set_mode(p[0], p[1])
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF if self.face == Face::Ardupilot => {
                self.guided_takeoff(p[6])
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let main = p[1];
                let sub = p[2];
                if !(main.is_finite()
                    && (0.0..=255.0).contains(&main)
                    && sub.is_finite()
                    && (0.0..=255.0).contains(&sub))
                {
                    self.counters.bad_values += 1;
                    MavResult::MAV_RESULT_DENIED
                } else {
                    self.do_set_mode(t, p[0], px4::custom_mode(main as u8, sub as u8))
                }
            }
            MavCmd::MAV_CMD_NAV_LAND => match self.set_mode(t, Mode::Land) {
                Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                if !self.armed {
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                } else {
                    // param7: altitude above home (m) when finite and > 0 (PX4 takes AMSL).
                    let alt = if p[6].is_finite() && p[6] > 0.0 && p[6] < 1000.0 {
                        p[6] as f64
                    } else {
                        self.params.takeoff_alt_m
                    };
                    self.failsafe = Failsafe::None;
                    self.enter_mode(Mode::Takeoff);
                    self.pc.target.z = self.home.z - alt;
                    MavResult::MAV_RESULT_ACCEPTED
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE | MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                let id = if cmd == MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES {
                    ID_AUTOPILOT_VERSION as f32
                } else {
                    p[0]
                };
                match (id.is_finite() && id >= 0.0)
                    .then(|| self.message_by_id(t, id as u32))
                    .flatten()
                {
                    Some(m) => {
                        extra = Some(m);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => {
                        self.counters.unsupported += 1;
                        MavResult::MAV_RESULT_DENIED
                    }
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.set_interval(t, p[0], p[1]),
            _ => {
                self.counters.unsupported += 1;
                MavResult::MAV_RESULT_UNSUPPORTED
            }
        };
        self.ack(cmd, result, out);
        if let Some(m) = extra {
            out.push(m);
        }
    }

    fn set_interval(&mut self, t: f64, id: f32, interval_us: f32) -> MavResult {
        if !(id.is_finite() && interval_us.is_finite()) {
            self.counters.bad_values += 1;
            return MavResult::MAV_RESULT_DENIED;
        }
        let min = 1.0 / self.params.physics_hz;
        let Some(s) = self.streams.iter_mut().find(|s| s.id as f32 == id) else {
            self.counters.unsupported += 1;
            return MavResult::MAV_RESULT_UNSUPPORTED;
        };
        s.interval = if interval_us < 0.0 {
            None
        } else if interval_us == 0.0 {
            Some(s.default_interval)
        } else {
            Some((interval_us as f64 * 1e-6).max(min))
        };
        s.next_due = t;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// Streamed messages due at `t` (and an immediate HEARTBEAT after a state change).
    pub fn telemetry(&mut self, t: f64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        if self.pending_heartbeat {
            self.pending_heartbeat = false;
            out.push(self.heartbeat());
        }
        for k in 0..self.streams.len() {
            let s = self.streams[k];
            let Some(iv) = s.interval else { continue };
            if t + 1e-9 >= s.next_due {
                let next = s.next_due + iv;
                self.streams[k].next_due = if next < t { t + iv } else { next };
                if let Some(m) = self.message_by_id(t, s.id) {
                    out.push(m);
                }
            }
        }
        out
    }

    fn landed_state(&self) -> MavLandedState {
        if self.plant.is_on_ground() {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        } else if !self.armed {
            MavLandedState::MAV_LANDED_STATE_IN_AIR
        } else {
            match self.mode {
                Mode::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                Mode::Guided if self.ap.guided == Guided::Takeoff => {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                }
                Mode::Land => MavLandedState::MAV_LANDED_STATE_LANDING,
                _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
            }
        }
    }

    /// HEARTBEAT as PX4 sends it.
    pub fn heartbeat(&self) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let status = if self.failsafe != Failsafe::None {
            MavState::MAV_STATE_CRITICAL
        } else if self.armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        let (autopilot, custom_mode) = match self.face {
            Face::Px4 => (MavAutopilot::MAV_AUTOPILOT_PX4, self.mode.custom_mode()),
            Face::Ardupilot => ardupilot::heartbeat_fields(&self.ap),
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        })
    }

    fn noise(&mut self) -> Noise {
        self.params.noise.unwrap_or_default()
    }

    fn noisy3(&mut self, v: Vector3<f64>, std: f64) -> Vector3<f64> {
        if std > 0.0 {
            let r = &mut self.noise_rng;
            v + Vector3::new(gauss(r), gauss(r), gauss(r)) * std
        } else {
            v
        }
    }

    fn message_by_id(&mut self, t: f64, id: u32) -> Option<MavMessage> {
        let ms = (t * 1000.0) as u32;
        let s = self.plant.state;
        let n = self.noise();
        Some(match id {
            0 => self.heartbeat(),
            1 => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
                let c = &self.counters;
                let sat = |x: u64| x.min(u16::MAX as u64) as u16;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 100,
                    voltage_battery: 16200,
                    current_battery: -1,
                    drop_rate_comm: 0,
                    // errors_comm: all bad input; count1: bad datagrams + parse errors;
                    // count2: bad values; count3: wrong target; count4: clamped setpoints.
                    errors_comm: sat(c.bad_total()),
                    errors_count1: sat(c.bad_datagrams + c.parse_errors),
                    errors_count2: sat(c.bad_values),
                    errors_count3: sat(c.wrong_target),
                    errors_count4: sat(c.clamped),
                    battery_remaining: 100,
                })
            }
            30 | 31 => {
                let q = if n.att_rad > 0.0 {
                    let d = self.noisy3(Vector3::zeros(), n.att_rad);
                    s.q * UnitQuaternion::from_scaled_axis(d)
                } else {
                    s.q
                };
                let w = self.noisy3(s.w, n.rate_radps);
                if id == 30 {
                    let (roll, pitch, yaw) = q.euler_angles();
                    MavMessage::ATTITUDE(ATTITUDE_DATA {
                        time_boot_ms: ms,
                        roll: roll as f32,
                        pitch: pitch as f32,
                        yaw: yaw as f32,
                        rollspeed: w.x as f32,
                        pitchspeed: w.y as f32,
                        yawspeed: w.z as f32,
                    })
                } else {
                    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                        time_boot_ms: ms,
                        q1: q.w as f32,
                        q2: q.i as f32,
                        q3: q.j as f32,
                        q4: q.k as f32,
                        rollspeed: w.x as f32,
                        pitchspeed: w.y as f32,
                        yawspeed: w.z as f32,
                    })
                }
            }
            32 => {
                let p = self.noisy3(s.p, n.pos_m);
                let v = self.noisy3(s.v, n.vel_mps);
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: ms,
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
                landed_state: self.landed_state(),
            }),
            ID_AUTOPILOT_VERSION => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                uid: self.sysid as u64,
                flight_sw_version: 0x010E_00FF,
                ..Default::default()
            }),
            33 => {
                let o = self.origin.as_ref()?;
                let yaw = s.q.euler_angles().2;
                crate::global::global_position_int(o, ms, s.p, s.v, yaw, self.home)
            }
            24 => crate::global::gps_raw_int(self.origin.as_ref()?, t, s.p, s.v),
            ID_HOME_POSITION => MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: self
                    .origin
                    .map_or(0, |o| crate::global::lat_lon_alt(&o, self.home).0),
                longitude: self
                    .origin
                    .map_or(0, |o| crate::global::lat_lon_alt(&o, self.home).1),
                altitude: self
                    .origin
                    .map_or(0, |o| crate::global::lat_lon_alt(&o, self.home).2),
                x: self.home.x as f32,
                y: self.home.y as f32,
                z: self.home.z as f32,
                q: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            }),
            _ => return None,
        })
    }

    /// CSV header of the ground-truth log.
    pub const TRUTH_HEADER: &'static str =
        "t,sysid,x,y,z,vx,vy,vz,qw,qx,qy,qz,p,q,r,thrust_n,armed,mode";

    /// One ground-truth CSV row (NED/FRD, SI).
    pub fn truth_row(&self, t: f64) -> String {
        let s = &self.plant.state;
        format!(
            "{:.4},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6},{:.6},{:.5},{:.5},{:.5},{:.4},{},{}",
            t,
            self.sysid,
            s.p.x,
            s.p.y,
            s.p.z,
            s.v.x,
            s.v.y,
            s.v.z,
            s.q.w,
            s.q.i,
            s.q.j,
            s.q.k,
            s.w.x,
            s.w.y,
            s.w.z,
            s.f,
            self.armed as u8,
            self.mode_name()
        )
    }
}
