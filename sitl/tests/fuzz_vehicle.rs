//! Fuzz/property test of the SITL vehicle's receive path: hostile datagrams (crate
//! `swarm-fuzzgen`) go through the real `runner::decode_datagram` and `Vehicle::handle`, as the
//! runner's inbox drain does, and the vehicle is stepped between inputs. Every input is counted
//! into one outcome class; no input may panic, the state and the set-point stay finite, replies
//! stay bounded and encodable.
//!
//! CI runs 5 * 10^4 (unsigned) and 2 * 10^4 (signed) inputs; `SWARM_FUZZ_INPUTS=10000000 cargo test --release -p swarm-sitl
//! --test fuzz_vehicle -- --nocapture` is the benchmark (docs/performance.md, "Fuzzing").

use mavlink::dialects::common::*;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use nalgebra::Vector3;
use swarm_config::SigningKey;
use swarm_fuzzgen::{drive, inputs_from_env, seed_from_env, Generator, Input, Kind, Rng, PANIC};
use swarm_sitl::options::{Physics, SitlParams, SpawnKind, VehicleSpec};
use swarm_sitl::runner::decode_datagram;
use swarm_sitl::signing::VehicleSigning;
use swarm_sitl::vehicle::{px4, Counters, Vehicle};

const SYSID: u8 = 7;
const GCS: (u8, u8) = (250, 190);
const KEY: [u8; 32] = [0x42; 32];

fn vehicle(spawn: SpawnKind) -> Vehicle {
    let spec = VehicleSpec {
        sysid: SYSID,
        spawn_ned: Vector3::new(1.0, -2.0, 0.0),
        start_ned: Vector3::new(1.0, -2.0, -3.0),
        bind: "127.0.0.1:0".parse().unwrap(),
        send_to: None,
        physics: Physics {
            mass: 5.0,
            inertia: [0.5, 0.5, 1.0],
            g: 9.8,
            max_thrust_n: 98.0,
        },
        origin: None,
        autopilot: Default::default(),
    };
    let p = SitlParams {
        spawn,
        ..Default::default()
    };
    Vehicle::new(&spec, &p, 0)
}

/// The commands the vehicle implements, plus a few it does not.
#[allow(deprecated)]
const COMMANDS: [MavCmd; 10] = [
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_NAV_TAKEOFF,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_DO_REPOSITION,
    MavCmd::MAV_CMD_MISSION_START,
    MavCmd::MAV_CMD_DO_PAUSE_CONTINUE,
];

/// Command parameters: plausible values for the command, hostile ones now and then.
fn params(r: &mut Rng, cmd: MavCmd) -> [f32; 7] {
    let mut p = [0f32; 7];
    for x in p.iter_mut() {
        *x = r.f32_hostile(-10.0, 10.0);
    }
    if r.chance(70) {
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                p[0] = *r.pick(&[0.0, 1.0]);
                p[1] = *r.pick(&[0.0, px4::FORCE_MAGIC]);
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                p[0] = 1.0;
                p[1] = *r.pick(&[3.0, 4.0, 6.0, 7.0]);
                p[2] = *r.pick(&[0.0, 2.0, 3.0, 6.0]);
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => p[0] = *r.pick(&[0.0, 1.0, 30.0, 31.0, 32.0, 148.0]),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                p[0] = *r.pick(&[0.0, 30.0, 32.0, 245.0]);
                p[1] = *r.pick(&[-1.0, 0.0, 1.0, 1e4, 1e9]);
            }
            _ => {}
        }
    }
    p
}

#[allow(deprecated)]
fn message(r: &mut Rng) -> MavMessage {
    let target_system = r.id(&[SYSID, 0]);
    let target_component = r.id(&[1, 0]);
    match r.below(10) {
        0..=3 => MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: r.u32(),
            q: [1.0, 0.0, 0.0, 0.0].map(|x| if r.chance(5) { f32::NAN } else { x }),
            body_roll_rate: r.f32_hostile(-8.0, 8.0),
            body_pitch_rate: r.f32_hostile(-8.0, 8.0),
            body_yaw_rate: r.f32_hostile(-4.0, 4.0),
            thrust: r.f32_hostile(-0.2, 1.2),
            target_system,
            target_component,
            type_mask: if r.chance(80) {
                AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            } else {
                AttitudeTargetTypemask::from_bits_truncate(r.u8())
            },
        }),
        4..=6 => {
            let command = *r.pick(&COMMANDS);
            let p = params(r, command);
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command,
                target_system,
                target_component,
                confirmation: r.u8(),
            })
        }
        7 => {
            let command = *r.pick(&COMMANDS);
            let p = params(r, command);
            MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                x: r.u32() as i32,
                y: r.u32() as i32,
                z: p[6],
                command,
                target_system,
                target_component,
                frame: MavFrame::MAV_FRAME_LOCAL_NED,
                current: r.u8(),
                autocontinue: r.u8(),
            })
        }
        8 => MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode: if r.chance(70) {
                px4::custom_mode(*r.pick(&[3, 4, 6, 9]), *r.pick(&[0, 2, 3, 6]))
            } else {
                r.u32()
            },
            target_system,
            base_mode: MavModeFlag::from_bits_truncate(if r.chance(80) { 1 } else { r.u8() }),
        }),
        _ => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..Default::default()
        }),
    }
}

/// Which counter an input moved, most significant first.
fn outcome(before: &Counters, after: &Counters, acks_ok: bool, acks: usize) -> &'static str {
    let d = |f: fn(&Counters) -> u64| f(after) - f(before);
    if d(|c| c.setpoints) > 0 || (acks > 0 && acks_ok) {
        "accepted"
    } else if d(|c| c.bad_values) + d(|c| c.unsupported) > 0 || acks > 0 {
        "rejected"
    } else if d(|c| c.wrong_target) > 0 {
        "wrong_target"
    } else if d(|c| c.parse_errors) > 0 {
        "parse_error"
    } else if d(|c| c.signing_refused()) > 0 {
        "signing_refused"
    } else if d(|c| c.bad_datagrams) > 0 {
        "no_frame"
    } else {
        "ignored"
    }
}

fn finite3(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// One input through the vehicle's receive path, then one physics step.
struct Target {
    v: Vehicle,
    signing: Option<VehicleSigning>,
    t: f64,
    dt: f64,
    inputs: u64,
}

impl Target {
    fn new(spawn: SpawnKind, signed: bool) -> Target {
        Target {
            v: vehicle(spawn),
            signing: signed.then(|| VehicleSigning::new(&SigningKey::from_bytes(KEY))),
            t: 0.0,
            dt: 1.0 / SitlParams::default().physics_hz,
            inputs: 0,
        }
    }

    fn feed(&mut self, input: &Input) -> &'static str {
        let before = self.v.counters;
        // As the runner's inbox drain: decode, count a datagram without frames, handle each.
        let msgs = decode_datagram(&input.bytes, self.signing.as_ref(), &mut self.v.counters);
        if msgs.is_empty() && self.v.counters.signing_refused() == before.signing_refused() {
            self.v.counters.bad_datagrams += 1;
        }
        let mut replies = Vec::new();
        for m in &msgs {
            replies.extend(self.v.handle(self.t, m));
        }
        assert!(
            replies.len() <= 3 * msgs.len(),
            "{} replies to {} messages",
            replies.len(),
            msgs.len()
        );
        let mut acks = 0;
        let mut acks_ok = true;
        for r in &replies {
            if let MavMessage::COMMAND_ACK(a) = r {
                acks += 1;
                acks_ok &= a.result == MavResult::MAV_RESULT_ACCEPTED;
            }
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(MavHeader::default(), r);
        }
        self.v.step(self.t, self.dt);
        self.t += self.dt;
        self.inputs += 1;
        if self.inputs.is_multiple_of(16) {
            let _ = self.v.telemetry(self.t);
        }
        let s = &self.v.plant.state;
        assert!(
            finite3(&s.p) && finite3(&s.v) && finite3(&s.w) && s.f.is_finite(),
            "state not finite after {:?}: {s:?}",
            input.kind
        );
        assert!(s.q.coords.iter().all(|x| x.is_finite()), "attitude {s:?}");
        let sp = self.v.setpoint();
        assert!(
            finite3(&sp.rates) && sp.thrust.is_finite() && (0.0..=1.0).contains(&sp.thrust),
            "set-point {sp:?}"
        );
        outcome(&before, &self.v.counters, acks_ok, acks)
    }
}

fn run(seed: u64, signed: bool, default_inputs: u64) {
    let n = inputs_from_env(default_inputs);
    let mut gen = Generator::new(seed_from_env(seed), &[GCS, (255, 0)], message);
    if signed {
        gen = gen.with_signing(KEY);
    }
    // Unsigned: inputs alternate between a vehicle on the ground and one in the air. Signed: one
    // vehicle, so that a duplicated frame meets the signing state that saw the original.
    let mut targets = vec![Target::new(SpawnKind::Airborne, signed)];
    if !signed {
        targets.push(Target::new(SpawnKind::Ground, signed));
    }
    let mut k = 0usize;
    let tally = drive(n, &mut gen, |input| {
        k += 1;
        let m = targets.len();
        targets[k % m].feed(input)
    });
    println!("sitl vehicle (signed: {signed}): {}", tally.report());
    assert_eq!(tally.outcome(PANIC), 0, "panic: {:?}", tally.first_panic);
    assert_eq!(tally.total(), n, "every input counted once");
    assert_eq!(tally.inputs, n);
    for class in [
        "accepted",
        "rejected",
        "wrong_target",
        "parse_error",
        "no_frame",
    ] {
        assert!(tally.outcome(class) > 0, "no input was {class}");
    }
    let parse_errors: u64 = targets.iter().map(|t| t.v.counters.parse_errors).sum();
    assert!(parse_errors >= tally.outcome("parse_error"));
    if signed {
        assert!(tally.outcome("signing_refused") > 0);
        // Nothing that is not correctly signed and fresh is acted on.
        for kind in [
            Kind::Unsigned,
            Kind::BadSignature,
            Kind::ValidV1,
            Kind::Duplicated,
        ] {
            assert_eq!(tally.get(kind, "accepted"), 0, "{kind:?} accepted");
            assert_eq!(tally.get(kind, "rejected"), 0, "{kind:?} handled");
        }
    }
    // A frame that does not pass the CRC never reaches the handler.
    for kind in [Kind::WrongCrcExtra, Kind::Truncated] {
        assert_eq!(tally.get(kind, "accepted"), 0, "{kind:?} accepted");
    }
}

#[test]
fn sitl_vehicle_survives_hostile_datagrams() {
    run(0x5171_0001, false, 50_000);
}

#[test]
fn sitl_vehicle_survives_hostile_datagrams_signed() {
    run(0x5171_0002, true, 20_000);
}
