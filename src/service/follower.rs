//! From the law to setpoints: model-following with prediction.
//!
//! Feeding the law the *measured*, stale body rate puts the vehicle's rate loop and the link delay
//! inside the law's jerk feedback, which diverges at 10-30 ms of delay. Instead each vehicle keeps
//! an internal reference `ω_ref`, `f_t`, `ḟ_t`, integrated from the law's own command (`ω̇` from τ
//! by eq. 16, `f̈_t`), and hands *those* to the law; p̈ and p⃛ then follow from eq. 15 and 17.
//! The measured position, velocity and attitude are carried forward over their age, and a
//! disturbance observer on velocity adds `d̂` to p̈ so that mass error and wind leave no steady
//! offset (no position integrator: it would fight the collision rows).
//!
//! The setpoint sent is `ω_sp = ω_ref + ω̇ (dt/2 + 1/bw_rate)` (the lag of a first-order rate loop,
//! dropped when the vehicle has rate feed-forward) and `T = (f_t + ḟ_t (dt/2 + τ_motor)) / f_max`.

use nalgebra::{UnitQuaternion, Vector3};

use crate::model::quadrotor::angular_accel;
use crate::model::{Input, Kinematics, Params, State};

/// Settings of the model-following layer; defaults in `FollowerSettings::default()`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerSettings {
    /// Bandwidth of the vehicle's rate loop (rad/s); `None` = the vehicle has rate feed-forward.
    pub rate_bandwidth: Option<f64>,
    /// Time constant of the thrust response (s). Default 0.02.
    pub motor_tau: f64,
    /// Disturbance-observer bandwidth (rad/s); 0 disables it. Default 3.
    pub observer_bandwidth: f64,
    /// Thrust at normalized thrust 1 (N).
    pub max_thrust_n: f64,
    /// Lowest thrust commanded (N). Default 0.02 max_thrust_n.
    pub min_thrust_n: f64,
    /// A bound on the internal body-rate reference (rad/s). Default 20.
    pub max_rate: f64,
}

impl FollowerSettings {
    pub fn new(max_thrust_n: f64) -> Self {
        FollowerSettings {
            rate_bandwidth: Some(25.0),
            motor_tau: 0.02,
            observer_bandwidth: 3.0,
            max_thrust_n,
            min_thrust_n: 0.02 * max_thrust_n,
            max_rate: 20.0,
        }
    }
}

/// A telemetry sample carried to "now".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// ENU position and velocity, body FLU → ENU attitude.
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
    pub q: UnitQuaternion<f64>,
    /// Age of the sample (s): how far to carry it forward.
    pub age: f64,
}

/// A body-rate + thrust setpoint in the controller's frames (FLU rates, normalized thrust).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    pub rates_flu: Vector3<f64>,
    pub thrust: f64,
}

/// The per-vehicle model-following state.
#[derive(Debug, Clone)]
pub struct Follower {
    pub settings: FollowerSettings,
    pub params: Params,
    pub w_ref: Vector3<f64>,
    pub ft: f64,
    pub ftd: f64,
    /// Disturbance acceleration estimate (m/s², ENU).
    pub d_hat: Vector3<f64>,
    v_hat: Option<Vector3<f64>>,
    /// Whether the thrust reference sits at a limit (reported in telemetry).
    pub thrust_limited: bool,
}

impl Follower {
    pub fn new(params: Params, settings: FollowerSettings) -> Self {
        Follower {
            settings,
            params,
            w_ref: Vector3::zeros(),
            ft: params.mass * params.g,
            ftd: 0.0,
            d_hat: Vector3::zeros(),
            v_hat: None,
            thrust_limited: false,
        }
    }

    /// Back to level hover references (on the ground, before take-off).
    pub fn reset(&mut self) {
        *self = Follower::new(self.params, self.settings);
    }

    fn accel_model(&self, q: &UnitQuaternion<f64>) -> Vector3<f64> {
        // Eq. 15 with the internal thrust.
        q * Vector3::z() * (self.ft / self.params.mass) - Vector3::z() * self.params.g
    }

    /// The law's view of this vehicle now: the measurement carried over its age with the
    /// internal references, with `ω_ref`, `f_t`, `ḟ_t` and `d̂` (eq. 15, 17 give p̈, p⃛).
    /// `dt` is the control period (for the observer update).
    pub fn kinematics(&mut self, m: &Measurement, dt: f64) -> Kinematics {
        let tau = m.age.clamp(0.0, 0.5);
        let a = self.accel_model(&m.q) + self.d_hat;
        let p = m.p + m.v * tau + a * (0.5 * tau * tau);
        let v = m.v + a * tau;
        let q = m.q * UnitQuaternion::from_scaled_axis(self.w_ref * tau);
        // Disturbance observer (2nd order, on velocity): v̂' = a_model + d̂ + l1 (v − v̂),
        // d̂' = l2 (v − v̂).
        let wo = self.settings.observer_bandwidth;
        if wo > 0.0 {
            let a_now = self.accel_model(&q);
            let vh = self.v_hat.get_or_insert(v);
            let e = v - *vh;
            *vh += (a_now + self.d_hat + e * (2.0 * wo)) * dt;
            self.d_hat += e * (wo * wo * dt);
        }
        let state = State {
            p,
            v,
            q,
            w: self.w_ref,
            ft: self.ft,
            ftd: self.ftd,
        };
        Kinematics::from_state(&state, &self.params, self.d_hat)
    }

    /// Take the law's command for the next `dt`: return the setpoint to send and integrate the
    /// internal references over `dt`.
    pub fn apply(&mut self, u: &Input, dt: f64) -> Setpoint {
        let s = &self.settings;
        let wd = angular_accel(&self.w_ref, &u.tau, &self.params); // eq. 16
        let lead = dt / 2.0 + s.rate_bandwidth.map_or(0.0, |bw| 1.0 / bw);
        let rates_flu = self.w_ref + wd * lead;
        let thrust =
            ((self.ft + self.ftd * (dt / 2.0 + s.motor_tau)) / s.max_thrust_n).clamp(0.0, 1.0);
        // Integrate the references (semi-implicit Euler).
        self.w_ref += wd * dt;
        let n = self.w_ref.norm();
        if n > s.max_rate {
            self.w_ref *= s.max_rate / n;
        }
        self.ftd += u.ftdd * dt;
        self.ft += self.ftd * dt;
        self.thrust_limited = false;
        if self.ft > s.max_thrust_n {
            self.ft = s.max_thrust_n;
            self.ftd = self.ftd.min(0.0);
            self.thrust_limited = true;
        } else if self.ft < s.min_thrust_n {
            self.ft = s.min_thrust_n;
            self.ftd = self.ftd.max(0.0);
            self.thrust_limited = true;
        }
        Setpoint { rates_flu, thrust }
    }

    /// A level hover setpoint (the fallback for a non-finite command).
    pub fn hover_setpoint(&self) -> Setpoint {
        Setpoint {
            rates_flu: Vector3::zeros(),
            thrust: (self.params.mass * self.params.g / self.settings.max_thrust_n).clamp(0.0, 1.0),
        }
    }
}

#[cfg(test)]
mod tests {
    //! The follower and the law against a plant with a first-order rate loop, motor lag, delayed
    //! and slow telemetry, mass error and wind: the conditions the design was measured under.
    use super::*;
    use crate::ggplc::Baumgarte;
    use crate::leader::LeaderState;
    use crate::model::quadrotor::rk4_step;
    use crate::swarm::{LawSettings, SwarmLaw};
    use std::collections::VecDeque;

    struct Case {
        delay_s: f64,
        telemetry_hz: f64,
        mass_scale: f64,
        wind_n: f64,
        bw: f64,
        beta: Option<[f64; 4]>,
    }

    /// Returns the final position error (m) after flying to a point 2 m away and holding.
    fn fly(case: Case, use_model_following: bool) -> f64 {
        let nominal = Params {
            mass: 1.5,
            inertia: Vector3::new(0.03, 0.03, 0.05),
            g: 9.81,
        };
        let truth = Params {
            mass: nominal.mass * case.mass_scale,
            ..nominal
        };
        let max_thrust = 2.5 * nominal.mass * nominal.g;
        let mut set = FollowerSettings::new(max_thrust);
        set.rate_bandwidth = Some(case.bw);
        let mut f = Follower::new(nominal, set);
        let mut law = SwarmLaw::new(LawSettings {
            alpha: nominal.mass / 1e4,
            tracking: case.beta.map_or(
                Baumgarte::from_pairs([3.0, 4.0], [1.0, 1.0]),
                Baumgarte::from_beta,
            ),
            collision: Baumgarte::from_pairs([3.0, 4.0], [1.0, 1.0]),
            r: Vector3::new(1.0, 1.0, 1.0),
            yaw_damping: Some(2.0),
        });
        let target = LeaderState {
            p: [
                Vector3::new(2.0, -1.0, 3.0),
                Vector3::zeros(),
                Vector3::zeros(),
                Vector3::zeros(),
                Vector3::zeros(),
            ],
        };
        let mut plant = State::hover(Vector3::new(0.0, 0.0, 3.0), &truth);
        plant.ft = truth.mass * truth.g;
        let (dt_phys, dt_ctl) = (0.001, 0.005);
        let mut sp = f.hover_setpoint();
        let mut thrust_act = plant.ft;
        let mut samples: VecDeque<(f64, State)> = VecDeque::new();
        let mut last_tel = -1.0;
        let mut latest: Option<(f64, State)> = None;
        let wind = Vector3::new(case.wind_n, 0.0, 0.0);
        let steps = (12.0 / dt_phys) as usize;
        for k in 0..steps {
            let t = k as f64 * dt_phys;
            // Telemetry: sampled at telemetry_hz, delivered after delay_s.
            if t - last_tel >= 1.0 / case.telemetry_hz - 1e-9 {
                last_tel = t;
                samples.push_back((t, plant));
            }
            while samples
                .front()
                .is_some_and(|(ts, _)| t - ts >= case.delay_s)
            {
                latest = samples.pop_front();
            }
            if k % 5 == 0 {
                if let Some((ts, s)) = latest {
                    let m = Measurement {
                        p: s.p,
                        v: s.v,
                        q: s.q,
                        age: t - ts,
                    };
                    let mut kin = f.kinematics(&m, dt_ctl);
                    if !use_model_following {
                        // The naive way: the measured, stale body rates feed the law (and its
                        // jerk, eq. 17).
                        let st = State {
                            p: kin.p,
                            v: kin.v,
                            q: s.q,
                            w: s.w,
                            ft: f.ft,
                            ftd: f.ftd,
                        };
                        kin = Kinematics::from_state(&st, &nominal, f.d_hat);
                    }
                    let u = law.step(&[kin], &[nominal], &[target], &[]).unwrap()[0];
                    sp = f.apply(&u, dt_ctl);
                }
            }
            // Vehicle: first-order rate loop with feed-forward of the gyroscopic term; motor lag.
            let jw = truth.inertia.component_mul(&plant.w);
            let tau = truth
                .inertia
                .component_mul(&((sp.rates_flu - plant.w) * case.bw))
                + plant.w.cross(&jw);
            thrust_act += (sp.thrust * max_thrust - thrust_act) * (dt_phys / 0.02);
            plant.ft = thrust_act;
            plant.ftd = 0.0;
            let u = Input { ftdd: 0.0, tau };
            let mut next = rk4_step(&plant, &u, &truth, dt_phys);
            next.v += wind / truth.mass * dt_phys;
            plant = next;
            if !plant.p.norm().is_finite() || plant.p.norm() > 1e3 {
                return f64::INFINITY;
            }
        }
        (plant.p - target.p[0]).norm()
    }

    #[test]
    fn model_following_holds_with_delay_mass_error_and_wind() {
        let e = fly(
            Case {
                delay_s: 0.03,
                telemetry_hz: 50.0,
                mass_scale: 1.2,
                wind_n: 2.0,
                bw: 20.0,
                beta: None,
            },
            true,
        );
        assert!(e < 0.05, "final error {e} m");
        let e = fly(
            Case {
                delay_s: 0.1,
                telemetry_hz: 100.0,
                mass_scale: 1.0,
                wind_n: 0.0,
                bw: 15.0,
                beta: None,
            },
            true,
        );
        assert!(e < 0.05, "final error {e} m at 100 ms delay");
    }

    #[test]
    fn holds_with_the_papers_swap_gains() {
        let swap = Some([492.9803, 999.0483, 399.5673, 44.9958]);
        let e = fly(
            Case {
                delay_s: 0.03,
                telemetry_hz: 50.0,
                mass_scale: 1.0,
                wind_n: 0.0,
                bw: 20.0,
                beta: swap,
            },
            true,
        );
        assert!(e < 0.05, "final error {e} m");
    }

    #[test]
    fn observer_removes_mass_offset() {
        let with = fly(
            Case {
                delay_s: 0.0,
                telemetry_hz: 100.0,
                mass_scale: 1.2,
                wind_n: 0.0,
                bw: 25.0,
                beta: None,
            },
            true,
        );
        assert!(with < 0.02, "{with}");
    }
}
