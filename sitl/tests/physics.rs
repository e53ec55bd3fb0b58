//! Plant physics in-process, no wall clock: hover, vertical acceleration, roll sign, ground.

use nalgebra::Vector3;
use swarm_sitl::plant::{Command, Plant, PlantParams};

const DT: f64 = 0.001;

fn params(mass: f64, max_thrust: f64) -> PlantParams {
    PlantParams::with_physics(mass, [0.5, 0.5, 1.0], 9.8, max_thrust)
}

fn run(pl: &mut Plant, cmd: Command, seconds: f64) {
    let n = (seconds / DT).round() as usize;
    for _ in 0..n {
        pl.step(&cmd, &Vector3::zeros(), DT);
    }
}

#[test]
fn hover_thrust_holds_altitude_for_10_s() {
    let mut pl = Plant::airborne(params(5.0, 98.0), Vector3::new(1.0, 2.0, -10.0), 0.0);
    let cmd = Command {
        rates: Vector3::zeros(),
        thrust: pl.hover_thrust(),
    };
    assert!((cmd.thrust - 0.5).abs() < 1e-12);
    run(&mut pl, cmd, 10.0);
    assert!((pl.state.p.z + 10.0).abs() < 0.05, "z = {}", pl.state.p.z);
    assert!((pl.state.p - Vector3::new(1.0, 2.0, -10.0)).norm() < 1e-6);
}

#[test]
fn thrust_above_hover_gives_t_max_over_m_minus_g() {
    // Not the paper's numbers, so a hard-coded 2 m g mapping would fail.
    let (m, fmax, t) = (1.5, 30.0, 0.7);
    let mut pl = Plant::airborne(params(m, fmax), Vector3::new(0.0, 0.0, -50.0), 0.0);
    let cmd = Command {
        rates: Vector3::zeros(),
        thrust: t,
    };
    run(&mut pl, cmd, 0.2); // motor lag settles (10 τ)
    let v1 = pl.state.v.z;
    run(&mut pl, cmd, 1.0);
    let v2 = pl.state.v.z;
    let a_up = -(v2 - v1) / 1.0;
    let expected = t * fmax / m - 9.8;
    assert!(
        (a_up - expected).abs() < 0.02 * expected,
        "a_up = {a_up}, expected {expected}"
    );
}

#[test]
fn roll_rate_step_gives_quarter_radian_right_wing_down() {
    let mut pl = Plant::airborne(params(5.0, 98.0), Vector3::new(0.0, 0.0, -50.0), 0.0);
    let hover = pl.hover_thrust();
    run(
        &mut pl,
        Command {
            rates: Vector3::new(0.5, 0.0, 0.0),
            thrust: hover,
        },
        0.5,
    );
    run(
        &mut pl,
        Command {
            rates: Vector3::zeros(),
            thrust: hover,
        },
        0.5,
    );
    let (roll, pitch, _) = pl.euler();
    assert!((roll - 0.25).abs() < 0.15 * 0.25, "roll = {roll}");
    assert!(pitch.abs() < 0.01, "pitch = {pitch}");
    // Right wing (body +y, FRD) points down (NED +z).
    let right = pl.state.q * Vector3::y();
    assert!(right.z > 0.2, "right wing {right:?}");
    // Rolled right with thrust: accelerates to the right (east when facing north).
    assert!(pl.state.v.y > 0.0 && pl.state.v.x.abs() < 1e-6);
}

#[test]
fn pitch_up_accelerates_backwards() {
    let mut pl = Plant::airborne(params(5.0, 98.0), Vector3::new(0.0, 0.0, -50.0), 0.0);
    let hover = pl.hover_thrust();
    run(
        &mut pl,
        Command {
            rates: Vector3::new(0.0, 0.4, 0.0),
            thrust: hover,
        },
        0.5,
    );
    let (_, pitch, _) = pl.euler();
    assert!(pitch > 0.1, "pitch = {pitch}");
    assert!(pl.state.v.x < 0.0, "v = {:?}", pl.state.v);
}

#[test]
fn ground_holds_below_hover_and_releases_above() {
    let mut pl = Plant::on_ground(params(5.0, 98.0), Vector3::new(3.0, 4.0, 0.0));
    run(
        &mut pl,
        Command {
            rates: Vector3::new(1.0, 0.0, 0.0),
            thrust: 0.3,
        },
        1.0,
    );
    assert!(pl.is_on_ground());
    assert_eq!(pl.state.p, Vector3::new(3.0, 4.0, 0.0));
    assert!(pl.euler().0.abs() < 1e-12, "stays level on the ground");
    run(
        &mut pl,
        Command {
            rates: Vector3::zeros(),
            thrust: 0.7,
        },
        1.0,
    );
    assert!(!pl.is_on_ground());
    assert!(pl.state.p.z < -0.5, "z = {}", pl.state.p.z);
}

#[test]
fn yaw_gyroscopic_coupling_conserves_momentum_without_torque() {
    // With zero gains the rate loop applies no torque: J ω must be conserved in magnitude.
    let mut p = params(5.0, 98.0);
    p.rate_kp = [0.0; 3];
    p.rate_ki = [0.0; 3];
    p.inertia = [0.3, 0.5, 0.9];
    let mut pl = Plant::airborne(p, Vector3::new(0.0, 0.0, -1000.0), 0.0);
    pl.state.w = Vector3::new(0.3, 1.0, 0.2);
    let j = Vector3::new(0.3, 0.5, 0.9);
    let h0 = j.component_mul(&pl.state.w).norm();
    let e0 = pl.state.w.dot(&j.component_mul(&pl.state.w));
    run(&mut pl, Command { rates: Vector3::zeros(), thrust: 0.5 }, 2.0);
    let h1 = j.component_mul(&pl.state.w).norm();
    let e1 = pl.state.w.dot(&j.component_mul(&pl.state.w));
    assert!((h1 - h0).abs() < 1e-6 && (e1 - e0).abs() < 1e-6, "{h0} {h1} {e0} {e1}");
    assert!((pl.state.w - Vector3::new(0.3, 1.0, 0.2)).norm() > 0.01, "ω must precess");
}
