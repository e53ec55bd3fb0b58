//! The plant: one nonlinear quadrotor in NED/FRD with a PX4-like body-rate loop and motor lag.
//!
//! State: position `p` and velocity `v` (NED, m, m/s), attitude as a unit quaternion `q`
//! (body FRD → NED, Hamilton), body rates `ω` (FRD, rad/s) and the actual thrust `f` (N, the
//! first-order motor lag state). Inputs: commanded body rates and normalized thrust `T ∈ [0, 1]`.
//!
//! Equations (written here from scratch in NED/FRD; the controller's ENU model is not used):
//! - eq. 15 in NED: `m p̈ = m g e3 − f R e3 + F_ext` (thrust along −z_B, gravity along +z),
//! - eq. 16: `J ω̇ = τ − ω × J ω`,
//! - `q̇ = ½ q ⊗ (0, ω)`,
//! - motor lag: `ḟ = (T·f_max − f) / τ_m`.
//!
//! The rate controller (PX4 `RateControl` style, here in angular-acceleration units and scaled by
//! J) runs once per physics step and holds its torque over the RK4 step:
//! `τ = J (Kp e + Ki ∫e − Kd ω̇ + Kff ω_sp)`, `e = ω_sp − ω`, each axis saturated at `max_torque`.
//! The integrator is clamped and frozen while landed (PX4 resets it on the ground).
//!
//! Ground contact: the ground is the plane `z = ground_z` (NED, down positive). A vehicle that
//! would sink below it is put back on it, stopped, levelled (yaw kept) and flagged `on_ground`.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Physical and inner-loop parameters of one plant (the *true* vehicle).
#[derive(Debug, Clone, PartialEq)]
pub struct PlantParams {
    /// True mass (kg).
    pub mass: f64,
    /// True principal inertia [Ix, Iy, Iz] (kg m²).
    pub inertia: [f64; 3],
    pub g: f64,
    /// Thrust at T = 1 (N).
    pub max_thrust_n: f64,
    /// Motor/thrust first-order time constant (s).
    pub motor_tau_s: f64,
    pub rate_kp: [f64; 3],
    pub rate_ki: [f64; 3],
    pub rate_kd: [f64; 3],
    pub rate_ff: [f64; 3],
    /// Integrator clamp (rad/s² of angular acceleration).
    pub rate_i_limit: [f64; 3],
    /// Torque saturation per axis (N m).
    pub max_torque_nm: [f64; 3],
    /// Ground plane (NED z, m).
    pub ground_z: f64,
}

impl PlantParams {
    /// Parameters with the default inner loop for a vehicle of the given physics.
    pub fn with_physics(mass: f64, inertia: [f64; 3], g: f64, max_thrust_n: f64) -> Self {
        PlantParams {
            mass,
            inertia,
            g,
            max_thrust_n,
            motor_tau_s: 0.02,
            rate_kp: [20.0, 20.0, 10.0],
            rate_ki: [5.0, 5.0, 2.0],
            rate_kd: [0.0; 3],
            rate_ff: [0.0; 3],
            rate_i_limit: [3.0, 3.0, 3.0],
            max_torque_nm: default_max_torque(max_thrust_n),
            ground_z: 0.0,
        }
    }
}

/// Default torque limits: roll/pitch as two motors at full thrust on a 0.25 m arm, yaw 5 % of
/// full thrust in N m.
pub fn default_max_torque(max_thrust_n: f64) -> [f64; 3] {
    [
        0.125 * max_thrust_n,
        0.125 * max_thrust_n,
        0.05 * max_thrust_n,
    ]
}

/// What the inner loop is asked to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Body rates FRD (rad/s).
    pub rates: Vector3<f64>,
    /// Normalized thrust in [0, 1].
    pub thrust: f64,
}

impl Command {
    pub fn idle() -> Self {
        Command {
            rates: Vector3::zeros(),
            thrust: 0.0,
        }
    }
}

/// Rigid-body state (NED/FRD, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
    pub q: UnitQuaternion<f64>,
    pub w: Vector3<f64>,
    /// Actual thrust (N).
    pub f: f64,
}

/// Time derivative of [`State`] (quaternion as raw components).
#[derive(Clone, Copy)]
struct Deriv {
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: Quaternion<f64>,
    w: Vector3<f64>,
    f: f64,
}

/// One simulated quadrotor.
#[derive(Debug, Clone)]
pub struct Plant {
    pub params: PlantParams,
    pub state: State,
    integ: Vector3<f64>,
    prev_w: Vector3<f64>,
    on_ground: bool,
    /// Torque applied over the last step (N m), for logs and tests.
    pub last_torque: Vector3<f64>,
}

impl Plant {
    /// A plant at rest on the ground at `p` (NED; `p.z` is the ground).
    pub fn on_ground(params: PlantParams, p: Vector3<f64>) -> Self {
        let mut params = params;
        params.ground_z = p.z;
        Plant {
            params,
            state: State {
                p,
                v: Vector3::zeros(),
                q: UnitQuaternion::identity(),
                w: Vector3::zeros(),
                f: 0.0,
            },
            integ: Vector3::zeros(),
            prev_w: Vector3::zeros(),
            on_ground: true,
            last_torque: Vector3::zeros(),
        }
    }

    /// A plant at rest in the air at `p` with its motors already at hover thrust.
    pub fn airborne(params: PlantParams, p: Vector3<f64>, ground_z: f64) -> Self {
        let mut params = params;
        params.ground_z = ground_z;
        let f = params.mass * params.g;
        Plant {
            params,
            state: State {
                p,
                v: Vector3::zeros(),
                q: UnitQuaternion::identity(),
                w: Vector3::zeros(),
                f,
            },
            integ: Vector3::zeros(),
            prev_w: Vector3::zeros(),
            on_ground: false,
            last_torque: Vector3::zeros(),
        }
    }

    pub fn is_on_ground(&self) -> bool {
        self.on_ground
    }

    /// Normalized thrust that balances gravity for the true mass.
    pub fn hover_thrust(&self) -> f64 {
        self.params.mass * self.params.g / self.params.max_thrust_n
    }

    /// Rate controller: torque for the commanded rates (PX4 style PID + feed-forward).
    fn rate_control(&mut self, cmd: &Command, dt: f64) -> Vector3<f64> {
        let p = &self.params;
        let w = self.state.w;
        let e = cmd.rates - w;
        let w_dot = (w - self.prev_w) / dt;
        self.prev_w = w;
        let mut tau = Vector3::zeros();
        for k in 0..3 {
            if !self.on_ground {
                let lim = p.rate_i_limit[k];
                self.integ[k] = (self.integ[k] + p.rate_ki[k] * e[k] * dt).clamp(-lim, lim);
            } else {
                self.integ[k] = 0.0;
            }
            let acc = p.rate_kp[k] * e[k] + self.integ[k] - p.rate_kd[k] * w_dot[k]
                + p.rate_ff[k] * cmd.rates[k];
            let lim = p.max_torque_nm[k];
            tau[k] = (p.inertia[k] * acc).clamp(-lim, lim);
        }
        tau
    }

    fn deriv(&self, s: &State, tau: &Vector3<f64>, f_cmd: f64, f_ext: &Vector3<f64>) -> Deriv {
        let p = &self.params;
        let e3 = Vector3::z();
        // eq. 15 (NED): m p̈ = m g e3 − f R e3 + F_ext
        let acc = p.g * e3 - (s.f / p.mass) * (s.q * e3) + f_ext / p.mass;
        // eq. 16: J ω̇ = τ − ω × J ω
        let j = Vector3::new(p.inertia[0], p.inertia[1], p.inertia[2]);
        let jw = j.component_mul(&s.w);
        let w_dot = (tau - s.w.cross(&jw)).component_div(&j);
        // q̇ = ½ q ⊗ (0, ω)
        let q_dot = s.q.quaternion() * Quaternion::new(0.0, s.w.x, s.w.y, s.w.z) * 0.5;
        Deriv {
            p: s.v,
            v: acc,
            q: q_dot,
            w: w_dot,
            f: (f_cmd - s.f) / p.motor_tau_s,
        }
    }

    fn add(s: &State, d: &Deriv, h: f64) -> State {
        State {
            p: s.p + d.p * h,
            v: s.v + d.v * h,
            // Intermediate RK4 stages use the unnormalized sum, renormalized (keeps it a unit q).
            q: UnitQuaternion::new_normalize(s.q.quaternion() + d.q * h),
            w: s.w + d.w * h,
            f: s.f + d.f * h,
        }
    }

    /// Advance by `dt` (RK4) under `cmd` and the external force `f_ext` (NED, N).
    /// Non-finite commands are replaced by idle (the caller validates; this is a last guard).
    pub fn step(&mut self, cmd: &Command, f_ext: &Vector3<f64>, dt: f64) {
        let cmd = if cmd.rates.iter().all(|x| x.is_finite()) && cmd.thrust.is_finite() {
            *cmd
        } else {
            Command::idle()
        };
        let f_cmd = cmd.thrust.clamp(0.0, 1.0) * self.params.max_thrust_n;
        let tau = self.rate_control(&cmd, dt);
        self.last_torque = tau;
        let s0 = self.state;
        let k1 = self.deriv(&s0, &tau, f_cmd, f_ext);
        let k2 = self.deriv(&Self::add(&s0, &k1, dt / 2.0), &tau, f_cmd, f_ext);
        let k3 = self.deriv(&Self::add(&s0, &k2, dt / 2.0), &tau, f_cmd, f_ext);
        let k4 = self.deriv(&Self::add(&s0, &k3, dt), &tau, f_cmd, f_ext);
        let comb = |a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>, d: Vector3<f64>| {
            (a + 2.0 * b + 2.0 * c + d) * (dt / 6.0)
        };
        let q = s0.q.quaternion() + (k1.q + k2.q * 2.0 + k3.q * 2.0 + k4.q) * (dt / 6.0);
        let mut s = State {
            p: s0.p + comb(k1.p, k2.p, k3.p, k4.p),
            v: s0.v + comb(k1.v, k2.v, k3.v, k4.v),
            q: UnitQuaternion::new_normalize(q),
            w: s0.w + comb(k1.w, k2.w, k3.w, k4.w),
            f: s0.f + (k1.f + 2.0 * k2.f + 2.0 * k3.f + k4.f) * (dt / 6.0),
        };
        s.f = s.f.max(0.0);
        // Ground contact.
        if s.p.z >= self.params.ground_z {
            s.p.z = self.params.ground_z;
            if self.on_ground {
                // Resting contact: static friction keeps it where it stands.
                s.p.x = s0.p.x;
                s.p.y = s0.p.y;
            }
            s.v = Vector3::zeros();
            s.w = Vector3::zeros();
            let (_, _, yaw) = s.q.euler_angles();
            s.q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            self.on_ground = true;
        } else {
            self.on_ground = false;
        }
        self.state = s;
    }

    /// Euler angles ZYX (roll, pitch, yaw) of the attitude, rad.
    pub fn euler(&self) -> (f64, f64, f64) {
        self.state.q.euler_angles()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> PlantParams {
        PlantParams::with_physics(5.0, [0.5, 0.5, 1.0], 9.8, 98.0)
    }

    #[test]
    fn quaternion_stays_unit_under_fast_rates() {
        let mut pl = Plant::airborne(paper(), Vector3::new(0.0, 0.0, -100.0), 0.0);
        let cmd = Command {
            rates: Vector3::new(3.0, -2.0, 1.0),
            thrust: 0.5,
        };
        for _ in 0..3000 {
            pl.step(&cmd, &Vector3::zeros(), 0.001);
        }
        assert!((pl.state.q.quaternion().norm() - 1.0).abs() < 1e-12);
        // No gyroscopic compensation (as PX4): a small steady error remains at 3+ rad/s.
        assert!((pl.state.w - cmd.rates).norm() < 0.15, "w = {:?}", pl.state.w);
    }

    #[test]
    fn motor_lag_reaches_63_percent_at_tau() {
        let mut pl = Plant::airborne(paper(), Vector3::new(0.0, 0.0, -100.0), 0.0);
        pl.state.f = 0.0;
        let cmd = Command {
            rates: Vector3::zeros(),
            thrust: 1.0,
        };
        for _ in 0..20 {
            pl.step(&cmd, &Vector3::zeros(), 0.001);
        }
        let frac = pl.state.f / 98.0;
        assert!((frac - 0.632).abs() < 0.01, "frac = {frac}");
    }

    #[test]
    fn torque_saturates() {
        let mut pl = Plant::airborne(paper(), Vector3::new(0.0, 0.0, -100.0), 0.0);
        let cmd = Command {
            rates: Vector3::new(1000.0, 0.0, 0.0),
            thrust: 0.5,
        };
        pl.step(&cmd, &Vector3::zeros(), 0.001);
        assert!((pl.last_torque.x - 0.125 * 98.0).abs() < 1e-9);
    }
}
