//! The nonlinear quadrotor of the paper, §III-A (eq. 13-20), in ENU/FLU.
//!
//! The plant state is non-redundant: position `p`, velocity `ṗ`, attitude (unit quaternion, body →
//! inertial; never integrated Euler angles), body rates `ω_B = (p, q, r)`, thrust `f_t` and its rate
//! `ḟ_t`. Acceleration and jerk follow from eq. 15 and 17, so a controller fed by telemetry and an
//! integrated plant hand the law the same quantities.
//!
//! The law sees each drone as the fourth-order system of eq. 20,
//! `M_i ẋ_i = f_nc,i + B_i u_i` with `ẋ_i = (p⃜, ṙ)`, `u_i = (f̈_t, τ_B)`. `B_i` has orthogonal
//! columns, so `u = B⁻¹ f_c` is closed form ([`input_from_control_force`]).

use nalgebra::{Matrix4, UnitQuaternion, Vector3, Vector4};

use crate::config::Physical;

/// Physical parameters of one drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    pub mass: f64,
    /// (Ix, Iy, Iz), principal moments of inertia.
    pub inertia: Vector3<f64>,
    pub g: f64,
}

impl From<&Physical> for Params {
    fn from(p: &Physical) -> Self {
        Params {
            mass: p.mass,
            inertia: Vector3::from(p.inertia),
            g: p.g,
        }
    }
}

/// The plant state of one drone (ENU/FLU, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
    /// Body (FLU) → inertial (ENU) rotation; `R = [x_B y_B z_B]` of eq. 13.
    pub q: UnitQuaternion<f64>,
    /// ω_B = (p, q, r) in the body frame.
    pub w: Vector3<f64>,
    pub ft: f64,
    pub ftd: f64,
}

/// The law's command for one drone: `u_i = (f̈_t, τ_B)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Input {
    pub ftdd: f64,
    pub tau: Vector3<f64>,
}

impl State {
    /// Level hover at `p`: `f_t = m g`, everything else zero.
    pub fn hover(p: Vector3<f64>, par: &Params) -> State {
        State {
            p,
            v: Vector3::zeros(),
            q: UnitQuaternion::identity(),
            w: Vector3::zeros(),
            ft: par.mass * par.g,
            ftd: 0.0,
        }
    }

    /// Body axes `(x_B, y_B, z_B)` in the inertial frame (columns of R, eq. 13).
    pub fn axes(&self) -> [Vector3<f64>; 3] {
        let r = self.q.to_rotation_matrix();
        let m = r.matrix();
        [m.column(0).into(), m.column(1).into(), m.column(2).into()]
    }

    /// Eq. 15: `m p̈ = f_t z_B − m g e3`.
    pub fn accel(&self, par: &Params) -> Vector3<f64> {
        let [_, _, zb] = self.axes();
        zb * (self.ft / par.mass) - Vector3::z() * par.g
    }

    /// Eq. 17: `m p⃛ = ḟ_t z_B + f_t R ω̂ e3`, with `R ω̂ e3 = q x_B − p y_B`.
    pub fn jerk(&self, par: &Params) -> Vector3<f64> {
        let [xb, yb, zb] = self.axes();
        (zb * self.ftd + (xb * self.w.y - yb * self.w.x) * self.ft) / par.mass
    }
}

/// What the law needs of one drone at one instant: its kinematics up to jerk and the terms of
/// eq. 20. Built from a [`State`] (and, in the service, an estimated disturbance acceleration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
    pub a: Vector3<f64>,
    pub j: Vector3<f64>,
    /// Body axes in the inertial frame.
    pub axes: [Vector3<f64>; 3],
    pub w: Vector3<f64>,
    pub ft: f64,
    pub ftd: f64,
}

impl Kinematics {
    /// Kinematics of a state; `accel_offset` is added to `p̈` (a disturbance estimate, zero in the
    /// ideal plant).
    pub fn from_state(s: &State, par: &Params, accel_offset: Vector3<f64>) -> Kinematics {
        Kinematics {
            p: s.p,
            v: s.v,
            a: s.accel(par) + accel_offset,
            j: s.jerk(par),
            axes: s.axes(),
            w: s.w,
            ft: s.ft,
            ftd: s.ftd,
        }
    }
}

/// The non-control forces of eq. 20: `(f_ut, (Ix − Iy) p q)`, with the corrected `y_B` term
/// `(Ix + Iz − Iy) f_t q r / Ix − 2 ḟ_t p` (the paper prints `f_t` for `ḟ_t`; `docs/design.md`).
pub fn f_nc(k: &Kinematics, par: &Params) -> (Vector3<f64>, f64) {
    let [xb, yb, zb] = k.axes;
    let (ix, iy, iz) = (par.inertia.x, par.inertia.y, par.inertia.z);
    let (p, q, r) = (k.w.x, k.w.y, k.w.z);
    let f_ut = xb * ((iy + iz - ix) * k.ft * p * r / iy + 2.0 * k.ftd * q)
        + yb * ((ix + iz - iy) * k.ft * q * r / ix - 2.0 * k.ftd * p)
        - zb * (k.ft * (p * p + q * q));
    (f_ut, (ix - iy) * p * q)
}

/// `B_i` of eq. 20 (4×4): columns `f̈_t → z_B`, `τ1 → −f_t y_B / Ix`, `τ2 → f_t x_B / Iy`,
/// `τ3 → ṙ` row.
pub fn b_matrix(k: &Kinematics, par: &Params) -> Matrix4<f64> {
    let [xb, yb, zb] = k.axes;
    let c1 = -yb * (k.ft / par.inertia.x);
    let c2 = xb * (k.ft / par.inertia.y);
    Matrix4::new(
        zb.x, c1.x, c2.x, 0.0, //
        zb.y, c1.y, c2.y, 0.0, //
        zb.z, c1.z, c2.z, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    )
}

/// `u = B⁻¹ f_c` in closed form (`B`'s columns are orthogonal): with F the top three rows of `f_c`,
/// `f̈_t = z_B·F`, `τ1 = −Ix (y_B·F)/f_t`, `τ2 = Iy (x_B·F)/f_t`, `τ3 = f_c,4`.
/// `f_t` must be positive (the caller keeps it above a minimum).
pub fn input_from_control_force(
    k: &Kinematics,
    par: &Params,
    f: Vector3<f64>,
    f_yaw: f64,
) -> Input {
    let [xb, yb, zb] = k.axes;
    Input {
        ftdd: zb.dot(&f),
        tau: Vector3::new(
            -par.inertia.x * yb.dot(&f) / k.ft,
            par.inertia.y * xb.dot(&f) / k.ft,
            f_yaw,
        ),
    }
}

/// Eq. 16 solved for ω̇: `J ω̇ = τ − ω × J ω`.
pub fn angular_accel(w: &Vector3<f64>, tau: &Vector3<f64>, par: &Params) -> Vector3<f64> {
    let jw = par.inertia.component_mul(w);
    (tau - w.cross(&jw)).component_div(&par.inertia)
}

/// Snap by eq. 18 directly: `m p⃜ = f̈_t z_B + 2 ḟ_t R ω̂ e3 + f_t (R ω̂² e3 + R ω̇̂ e3)`.
/// Used to check eq. 20 (they must agree for every state and input).
pub fn snap_eq18(s: &State, u: &Input, par: &Params) -> Vector3<f64> {
    let r = s.q.to_rotation_matrix();
    let e3 = Vector3::z();
    let wd = angular_accel(&s.w, &u.tau, par);
    let w_e3 = s.w.cross(&e3);
    let w2_e3 = s.w.cross(&w_e3);
    let wd_e3 = wd.cross(&e3);
    (r * e3 * u.ftdd + r * w_e3 * (2.0 * s.ftd) + (r * w2_e3 + r * wd_e3) * s.ft) / par.mass
}

/// `ẋ = (p⃜, ṙ)` by eq. 20: `M ẋ = f_nc + B u`.
pub fn xdot_eq20(k: &Kinematics, u: &Input, par: &Params) -> Vector4<f64> {
    let (f_ut, yaw) = f_nc(k, par);
    let bu = b_matrix(k, par) * Vector4::new(u.ftdd, u.tau.x, u.tau.y, u.tau.z);
    Vector4::new(
        (f_ut.x + bu.x) / par.mass,
        (f_ut.y + bu.y) / par.mass,
        (f_ut.z + bu.z) / par.mass,
        (yaw + bu.w) / par.inertia.z,
    )
}

/// Time derivative of the plant state (eq. 15, 16, `Ṙ = R ω̂`), as used by the integrator.
#[derive(Debug, Clone, Copy)]
pub struct StateDot {
    pub pd: Vector3<f64>,
    pub vd: Vector3<f64>,
    /// dq/dt = ½ q ⊗ (0, ω).
    pub qd: nalgebra::Quaternion<f64>,
    pub wd: Vector3<f64>,
    pub ftd: f64,
    pub ftdd: f64,
}

/// Rigid-body dynamics of the ideal plant.
pub fn derivative(s: &State, u: &Input, par: &Params) -> StateDot {
    let pure = nalgebra::Quaternion::new(0.0, s.w.x, s.w.y, s.w.z);
    StateDot {
        pd: s.v,
        vd: s.accel(par),
        qd: s.q.into_inner() * pure * 0.5,
        wd: angular_accel(&s.w, &u.tau, par),
        ftd: s.ftd,
        ftdd: u.ftdd,
    }
}

/// `s + h·d` (quaternion renormalized).
pub fn advance(s: &State, d: &StateDot, h: f64) -> State {
    State {
        p: s.p + d.pd * h,
        v: s.v + d.vd * h,
        q: UnitQuaternion::from_quaternion(s.q.into_inner() + d.qd * h),
        w: s.w + d.wd * h,
        ft: s.ft + d.ftd * h,
        ftd: s.ftd + d.ftdd * h,
    }
}

/// One classical RK4 step of `h` with the input held constant over it.
pub fn rk4_step(s: &State, u: &Input, par: &Params, h: f64) -> State {
    let k1 = derivative(s, u, par);
    let k2 = derivative(&advance(s, &k1, h / 2.0), u, par);
    let k3 = derivative(&advance(s, &k2, h / 2.0), u, par);
    let k4 = derivative(&advance(s, &k3, h), u, par);
    let comb = |a: f64, b: f64, c: f64, d: f64| (a + 2.0 * b + 2.0 * c + d) / 6.0;
    let sum = StateDot {
        pd: (k1.pd + (k2.pd + k3.pd) * 2.0 + k4.pd) / 6.0,
        vd: (k1.vd + (k2.vd + k3.vd) * 2.0 + k4.vd) / 6.0,
        qd: (k1.qd + (k2.qd + k3.qd) * 2.0 + k4.qd) / 6.0,
        wd: (k1.wd + (k2.wd + k3.wd) * 2.0 + k4.wd) / 6.0,
        ftd: comb(k1.ftd, k2.ftd, k3.ftd, k4.ftd),
        ftdd: comb(k1.ftdd, k2.ftdd, k3.ftdd, k4.ftdd),
    };
    advance(s, &sum, h)
}

/// ZYX Euler angles (roll φ, pitch θ, yaw ψ) of eq. 13, for reporting only.
pub fn euler_zyx(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    q.euler_angles()
}

/// Tilt: the angle between the thrust axis `z_B` and `e3` (rad).
pub fn tilt(q: &UnitQuaternion<f64>) -> f64 {
    let zb = q * Vector3::z();
    zb.z.clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn params() -> Params {
        Params {
            mass: 5.0,
            inertia: Vector3::new(0.5, 0.7, 1.1),
            g: 9.8,
        }
    }

    fn random_state(rng: &mut impl Rng) -> State {
        let mut v3 = |s: f64| {
            Vector3::new(
                rng.gen_range(-s..s),
                rng.gen_range(-s..s),
                rng.gen_range(-s..s),
            )
        };
        let p = v3(3.0);
        let v = v3(2.0);
        let q = UnitQuaternion::from_scaled_axis(v3(1.2));
        let w = v3(2.0);
        State {
            p,
            v,
            q,
            w,
            ft: rng.gen_range(20.0..80.0),
            ftd: rng.gen_range(-10.0..10.0),
        }
    }

    fn random_input(rng: &mut impl Rng) -> Input {
        Input {
            ftdd: rng.gen_range(-50.0..50.0),
            tau: Vector3::new(
                rng.gen_range(-3.0..3.0),
                rng.gen_range(-3.0..3.0),
                rng.gen_range(-3.0..3.0),
            ),
        }
    }

    /// Eq. 20 (with the corrected y_B term) equals eq. 18 with ω̇ from eq. 16.
    #[test]
    fn eq20_equals_eq18() {
        let par = params();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let s = random_state(&mut rng);
            let u = random_input(&mut rng);
            let k = Kinematics::from_state(&s, &par, Vector3::zeros());
            let x = xdot_eq20(&k, &u, &par);
            let s18 = snap_eq18(&s, &u, &par);
            let err = (x.fixed_rows::<3>(0) - s18).norm();
            assert!(err < 1e-10 * (1.0 + s18.norm()), "eq20 vs eq18: {err}");
            let wd = angular_accel(&s.w, &u.tau, &par);
            assert!((x.w - wd.z).abs() < 1e-12);
        }
    }

    /// The paper's printed y_B term (f_t instead of ḟ_t) is wrong: it must disagree with eq. 18.
    #[test]
    fn paper_typo_would_be_caught() {
        let par = params();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let s = random_state(&mut rng);
        let k = Kinematics::from_state(&s, &par, Vector3::zeros());
        let (f_ut, _) = f_nc(&k, &par);
        let [_, yb, _] = k.axes;
        let typo = f_ut + yb * (2.0 * s.ftd * s.w.x) - yb * (2.0 * s.ft * s.w.x);
        let u = Input::default();
        let s18 = snap_eq18(&s, &u, &par) * par.mass;
        assert!((f_ut - s18).norm() < 1e-9);
        assert!((typo - s18).norm() > 1e-3);
    }

    /// Finite differences of the integrated rigid body: the jerk of eq. 17 and the snap of
    /// eq. 18/20 are the time derivatives of the acceleration of eq. 15 along a flight.
    #[test]
    fn finite_differences_of_integrated_body() {
        let par = params();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let s0 = random_state(&mut rng);
            let u = random_input(&mut rng);
            let h = 1e-4;
            // Integrate finely forward and backward.
            let fwd = |s: &State, n: usize, dt: f64| {
                (0..n).fold(*s, |acc, _| rk4_step(&acc, &u, &par, dt))
            };
            let sp1 = fwd(&s0, 10, h / 10.0);
            let sm1 = fwd(&s0, 10, -h / 10.0);
            let a = |s: &State| s.accel(&par);
            let j = |s: &State| s.jerk(&par);
            let jerk_fd = (a(&sp1) - a(&sm1)) / (2.0 * h);
            assert!(
                (jerk_fd - j(&s0)).norm() < 1e-5 * (1.0 + j(&s0).norm()),
                "jerk"
            );
            let snap_fd = (j(&sp1) - j(&sm1)) / (2.0 * h);
            let k = Kinematics::from_state(&s0, &par, Vector3::zeros());
            let snap = xdot_eq20(&k, &u, &par).fixed_rows::<3>(0).into_owned();
            assert!(
                (snap_fd - snap).norm() < 1e-4 * (1.0 + snap.norm()),
                "snap {snap_fd} vs {snap}"
            );
            let rdot_fd = (sp1.w.z - sm1.w.z) / (2.0 * h);
            assert!((rdot_fd - xdot_eq20(&k, &u, &par).w).abs() < 1e-6);
        }
    }

    #[test]
    fn analytic_b_inverse() {
        let par = params();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for _ in 0..100 {
            let s = random_state(&mut rng);
            let u = random_input(&mut rng);
            let k = Kinematics::from_state(&s, &par, Vector3::zeros());
            let fc = b_matrix(&k, &par) * Vector4::new(u.ftdd, u.tau.x, u.tau.y, u.tau.z);
            let back = input_from_control_force(&k, &par, fc.fixed_rows::<3>(0).into_owned(), fc.w);
            assert!((back.ftdd - u.ftdd).abs() < 1e-9 && (back.tau - u.tau).norm() < 1e-9);
        }
    }

    #[test]
    fn hover_is_an_equilibrium() {
        let par = params();
        let s = State::hover(Vector3::new(1.0, 2.0, 3.0), &par);
        let s1 = (0..1000).fold(s, |acc, _| rk4_step(&acc, &Input::default(), &par, 0.005));
        assert!((s1.p - s.p).norm() < 1e-12);
        assert!(s.accel(&par).norm() < 1e-12);
    }

    #[test]
    fn attitude_integration_passes_pitch_90() {
        // Euler rates (eq. 14) are singular at pitch ±90°; the quaternion is not.
        let par = params();
        let mut s = State::hover(Vector3::zeros(), &par);
        s.w = Vector3::new(0.0, 1.0, 0.0);
        let t = std::f64::consts::PI; // rotate 180° about y_B at 1 rad/s
        let n = 2000;
        let s1 = (0..n).fold(s, |acc, _| {
            rk4_step(&acc, &Input::default(), &par, t / n as f64)
        });
        assert!((tilt(&s1.q) - std::f64::consts::PI).abs() < 1e-6);
        assert!((s1.q.norm() - 1.0).abs() < 1e-12);
    }
}
