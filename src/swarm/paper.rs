//! Paper mode's tick (cuboid collision rows, one solve), with the cheap case cheap.
//!
//! A drone that no collision or obstacle row touches (most of a large, spread-out swarm) makes
//! four components of eq. 12 of its own: each of its x, y, z columns carries only its tracking
//! row `ẋ_c = b̂` (and its yaw column the damping row, or none). Those are solved in closed form
//! in the pass that forms them, with the arithmetic of the general solver's lone-column path
//! (`h = m + (1/α)·1`, `ẋ = (f + (1/α) b̂)/h`, `λ = (0 + 1·ẋ − b̂)/α`, `f_c = 0 − 1·λ`), so the
//! bits are the same; the drones the coupling rows touch ("coupled") go to the KKT solver as a
//! subsystem with their columns renumbered in drone order (four per drone) and their rows in
//! the order of the full system (tracking rows of the coupled drones, collision rows, obstacle
//! rows). Every component of that subsystem has the columns, rows, local numbering, masses and
//! warm start of the same component of the full system, hence the same bits.
//!
//! The per-drone pass writes each drone's slots only, so it runs in chunks on several threads
//! ([`Parallel`]) with the bits of one thread. Any input the solver would refuse (a mass, force
//! or target that is not finite) sends the tick through the general path, which names the
//! offender as before ([`SwarmLaw::set_general_path`] forces that path; it is the reference the
//! tests compare with).

use std::sync::Arc;

use nalgebra::Vector3;
use rayon::prelude::*;

use super::{active_set, LawError, LawSettings, Obstacle, StepStats, SwarmLaw};
use crate::ggplc::{PairRow, Row, SolveStats};
use crate::leader::LeaderState;
use crate::model::quadrotor::{f_nc, input_from_control_force};
use crate::model::{Input, Kinematics, Params, State};

/// Swarm size from which the per-drone pass runs on several threads by default: below it the
/// pass (about 0.1 µs a drone) costs less than waking a second thread (tens of µs on a loaded
/// host).
pub const PARALLEL_MIN_DRONES: usize = 2048;

/// "Not coupled" in [`PaperState::slot`].
const FREE: u32 = u32::MAX;

/// How the per-drone pass uses threads: `threads` workers (1: this thread only) once the swarm
/// has `min_drones` drones or more. The results are bit for bit those of one thread.
#[derive(Clone, Default)]
pub struct Parallel {
    threads: usize,
    min_drones: usize,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for Parallel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Parallel")
            .field("threads", &self.threads())
            .field("min_drones", &self.min_drones())
            .finish()
    }
}

impl Parallel {
    /// Threads of the per-drone pass (at least 1).
    pub fn threads(&self) -> usize {
        self.threads.max(1)
    }
    /// The pool to use for a swarm of `n` drones, if any.
    fn pool_for(&self, n: usize) -> Option<&rayon::ThreadPool> {
        match &self.pool {
            Some(pool) if self.threads() > 1 && n >= self.min_drones() => Some(pool),
            _ => None,
        }
    }
    /// Smallest swarm that uses them.
    pub fn min_drones(&self) -> usize {
        if self.min_drones == 0 {
            PARALLEL_MIN_DRONES
        } else {
            self.min_drones
        }
    }
}

/// Per-tick buffers of the paper path, owned by the law so that a steady tick does not allocate.
#[derive(Debug, Default)]
pub(super) struct PaperState {
    /// The last tick went through the closed-form path (`pair_rows` then holds only the
    /// coupling rows; the tracking rows' `b̂` are in `track_b`).
    pub(super) split: bool,
    /// `b̂` of every tracking row, in row order.
    pub(super) track_b: Vec<f64>,
    /// Tracking rows per drone (3, or 4 with yaw damping).
    pub(super) per_drone: usize,
    /// Drone → its index in the subsystem, `FREE` if not coupled.
    slot: Vec<u32>,
    /// The coupled drones, increasing.
    members: Vec<u32>,
    sub_m: Vec<f64>,
    sub_f: Vec<f64>,
    sub_x: Vec<f64>,
    sub_l: Vec<f64>,
    sub_fc: Vec<f64>,
    sub_rows: Vec<PairRow>,
    /// The last tick solved no subsystem (for `SolveStats::reused_structure`).
    last_empty: Option<(usize, usize)>,
}

/// The read-only inputs of the per-drone pass.
struct PassIn<'a> {
    drones: &'a [Kinematics],
    params: &'a [Params],
    targets: &'a [LeaderState],
    slot: &'a [u32],
    s: &'a LawSettings,
    per_drone: usize,
}

/// One chunk of the per-drone pass's outputs (drones `first..first + u.len()`).
struct PassOut<'a> {
    first: usize,
    m: &'a mut [f64],
    f: &'a mut [f64],
    x: &'a mut [f64],
    l: &'a mut [f64],
    b: &'a mut [f64],
    u: &'a mut [Input],
}

/// `M`, `f_nc` and the tracking rows' `b̂` of every drone of `o`; for the drones not coupled
/// also `ẋ`, `λ` and `u` in closed form. False if some value would fail the solver's checks.
fn drone_pass(inp: &PassIn, o: PassOut) -> bool {
    let (s, rpd) = (inp.s, inp.per_drone);
    let w = 1.0 / s.alpha;
    let mut ok = s.alpha.is_finite() & (s.alpha > 0.0);
    for d in 0..o.u.len() {
        let i = o.first + d;
        let (k, par, l) = (&inp.drones[i], &inp.params[i], &inp.targets[i]);
        let (f_ut, yaw) = f_nc(k, par);
        let m = [par.mass, par.mass, par.mass, par.inertia.z];
        let f = [f_ut.x, f_ut.y, f_ut.z, yaw];
        // Tracking rows (eq. 22, 26): g = p_i − p̄, g⁽⁴⁾ = s_i − p̄⁽⁴⁾.
        let e = [k.p - l.p[0], k.v - l.p[1], k.a - l.p[2], k.j - l.p[3]];
        let mut b = [0.0; 4];
        for a in 0..3 {
            b[a] = l.p[4][a]
                + s.tracking
                    .stabilized([e[0][a], e[1][a], e[2][a], e[3][a]], 0.0);
        }
        if let Some(kr) = s.yaw_damping {
            b[3] = -kr * k.w.z;
        }
        for c in 0..4 {
            ok &= (m[c] > 0.0) & (m[c] <= f64::MAX) & f[c].is_finite();
        }
        for &bh in &b[..rpd] {
            ok &= bh.is_finite();
        }
        o.m[4 * d..4 * d + 4].copy_from_slice(&m);
        o.f[4 * d..4 * d + 4].copy_from_slice(&f);
        o.b[rpd * d..rpd * d + rpd].copy_from_slice(&b[..rpd]);
        if inp.slot[i] != FREE {
            continue;
        }
        // The lone-column path of the solver, one row `1·ẋ_c = b̂` per column, and
        // `f_c = −Aᵀλ`; a yaw column without a row is free: `ẋ = f/m`, `f_c = 0`.
        let mut x = [0.0; 4];
        let mut fc = [0.0; 4];
        for c in 0..4 {
            if c < rpd {
                let (h, rhs) = (m[c] + w * 1.0, f[c] + w * b[c]);
                x[c] = rhs / h;
                let lam = ((0.0 + 1.0 * x[c]) - b[c]) / s.alpha;
                o.l[rpd * d + c] = lam;
                fc[c] = 0.0 - 1.0 * lam;
            } else {
                x[c] = f[c] / m[c];
            }
        }
        o.x[4 * d..4 * d + 4].copy_from_slice(&x);
        let fv = Vector3::new(fc[0], fc[1], fc[2]);
        o.u[d] = input_from_control_force(k, par, fv, fc[3]);
    }
    ok
}

impl SwarmLaw {
    /// Threads of paper mode's per-drone pass (1: this thread only, the default) and the
    /// smallest swarm that uses them (0: [`PARALLEL_MIN_DRONES`]). Bit for bit the same results
    /// whatever the values. With more than one thread the law owns a pool of that many
    /// workers, which [`SwarmLaw::kinematics_into`] uses too; safe mode's tick does not.
    pub fn set_threads(&mut self, threads: usize, min_drones: usize) {
        let threads = threads.max(1);
        let pool = if threads > 1 {
            // A pool that cannot be built (no threads left) leaves the pass on this thread.
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|k| format!("swarm-law-{k}"))
                .build()
                .ok()
                .map(Arc::new)
        } else {
            None
        };
        self.parallel = Parallel {
            threads: if pool.is_some() { threads } else { 1 },
            min_drones,
            pool,
        };
    }

    /// `Kinematics::from_state` of every drone (no acceleration offset: the ideal plant) into
    /// `out`, on the pool of [`SwarmLaw::set_threads`] when the swarm is large enough: each
    /// drone's own arithmetic, in drone order, whatever the threads.
    pub fn kinematics_into(&self, states: &[State], params: &[Params], out: &mut Vec<Kinematics>) {
        let one = |(s, p): (&State, &Params)| Kinematics::from_state(s, p, Vector3::zeros());
        out.clear();
        match self.parallel.pool_for(states.len()) {
            Some(pool) => pool.install(|| out.par_extend(states.par_iter().zip(params).map(one))),
            None => out.extend(states.iter().zip(params).map(one)),
        }
    }

    /// The threads setting ([`SwarmLaw::set_threads`]).
    pub fn parallel(&self) -> &Parallel {
        &self.parallel
    }

    /// Solve every component through the KKT solver, the closed-form drones too (`true`), or
    /// the closed form for the drones no coupling row touches (`false`, the default). Both give
    /// the same bits; the general path is the reference of the tests.
    pub fn set_general_path(&mut self, on: bool) {
        self.general_path = on;
    }

    /// The paper path of [`SwarmLaw::step`] (cuboid rows, one solve).
    pub(super) fn step_paper(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
        targets: &[LeaderState],
        obstacles: &[Obstacle],
        s: &LawSettings,
    ) -> Result<(), LawError> {
        if !self.general_path && self.step_split(drones, params, targets, obstacles, s)? {
            return Ok(());
        }
        self.step_general(drones, params, targets, obstacles, s)
    }

    /// Collision rows (eq. 23-26) into `pair_rows`, then obstacle rows: the same rows with only
    /// the live drone's column (obstacle snap and jerk taken as zero, acceleration as zero: it
    /// is propagated at constant velocity). Returns (collision, obstacle) row counts.
    fn coupling_rows(
        &mut self,
        drones: &[Kinematics],
        obstacles: &[Obstacle],
        s: &LawSettings,
    ) -> (usize, usize) {
        let start = self.pair_rows.len();
        self.positions.clear();
        self.positions.extend(drones.iter().map(|d| d.p));
        self.pair_list
            .pairs_within(&self.positions, s.r, &mut self.candidates);
        self.pairs.clear();
        let pair_rows = &mut self.pair_rows;
        active_set::cuboid_rows(
            &self.candidates,
            &self.positions,
            drones,
            &s.r,
            &s.collision,
            &mut self.pairs,
            |i, j, a, b_hat| {
                pair_rows.push(Row::pair(
                    4 * i + a as u32,
                    4 * j + a as u32,
                    1.0,
                    b_hat,
                    s.alpha,
                ))
            },
        );
        let collision_rows = self.pair_rows.len() - start;
        for o in obstacles {
            for (i, k) in drones.iter().enumerate() {
                let dp = k.p - o.p;
                if !active_set::cuboid_active(&dp, &s.r) {
                    continue;
                }
                let dv = k.v - o.v;
                for a in 0..3 {
                    let c = active_set::branch_target(dp[a], s.r[a]);
                    let b_hat = s.collision.stabilized([dp[a], dv[a], k.a[a], k.j[a]], c);
                    self.pair_rows
                        .push(Row::single((4 * i + a) as u32, 1.0, b_hat, s.alpha));
                }
            }
        }
        let obstacle_rows = self.pair_rows.len() - start - collision_rows;
        (collision_rows, obstacle_rows)
    }

    /// Every component through the solver (the reference path, and the path of a tick whose
    /// inputs the solver refuses: its error names the offender).
    fn step_general(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
        targets: &[LeaderState],
        obstacles: &[Obstacle],
        s: &LawSettings,
    ) -> Result<(), LawError> {
        // One store holds the tick's rows; the other is emptied, so `rows()` reads this tick's.
        self.paper.split = false;
        self.rows.clear();
        self.pair_rows.clear();
        self.m_diag.clear();
        self.f_nc.clear();
        // M and f_nc of eq. 20/21.
        for (k, par) in drones.iter().zip(params) {
            let (f_ut, yaw) = f_nc(k, par);
            self.m_diag
                .extend_from_slice(&[par.mass, par.mass, par.mass, par.inertia.z]);
            self.f_nc.extend_from_slice(&[f_ut.x, f_ut.y, f_ut.z, yaw]);
        }
        // Tracking rows (eq. 22, 26): g = p_i − p̄, g⁽⁴⁾ = s_i − p̄⁽⁴⁾.
        for (i, (k, l)) in drones.iter().zip(targets).enumerate() {
            let e = [k.p - l.p[0], k.v - l.p[1], k.a - l.p[2], k.j - l.p[3]];
            for a in 0..3 {
                let b_hat = l.p[4][a]
                    + s.tracking
                        .stabilized([e[0][a], e[1][a], e[2][a], e[3][a]], 0.0);
                self.pair_rows
                    .push(Row::single((4 * i + a) as u32, 1.0, b_hat, s.alpha));
            }
            if let Some(kr) = s.yaw_damping {
                self.pair_rows
                    .push(Row::single((4 * i + 3) as u32, 1.0, -kr * k.w.z, s.alpha));
            }
        }
        let tracking_rows = self.pair_rows.len();
        let (collision_rows, obstacle_rows) = self.coupling_rows(drones, obstacles, s);
        self.solve_kkt()?;
        self.controls_from_lambda(drones, params)?;
        self.stats = StepStats {
            tracking_rows,
            collision_rows,
            obstacle_rows,
            active_pairs: self.pairs.len(),
            ..Default::default()
        };
        Ok(())
    }

    /// The closed-form drones in one pass, the coupled ones as a subsystem. `Ok(false)`: some
    /// input the solver would refuse; the caller reruns the tick on the general path.
    fn step_split(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
        targets: &[LeaderState],
        obstacles: &[Obstacle],
        s: &LawSettings,
    ) -> Result<bool, LawError> {
        let n = drones.len();
        let rpd = if s.yaw_damping.is_some() { 4 } else { 3 };
        self.rows.clear();
        self.pair_rows.clear();
        let (collision_rows, obstacle_rows) = self.coupling_rows(drones, obstacles, s);
        self.mark_coupled(n);
        // Per drone: M, f_nc, tracking b̂; ẋ, λ and u of the drones not coupled.
        self.m_diag.resize(4 * n, 0.0);
        self.f_nc.resize(4 * n, 0.0);
        // `ẋ` keeps the last tick's values where this pass does not write (coupled drones):
        // their warm start, as in the general path.
        self.xdot.resize(4 * n, 0.0);
        self.lambda.resize(rpd * n + self.pair_rows.len(), 0.0);
        self.paper.track_b.resize(rpd * n, 0.0);
        self.inputs.resize(n, Input::default());
        let inp = PassIn {
            drones,
            params,
            targets,
            slot: &self.paper.slot,
            s,
            per_drone: rpd,
        };
        let out = PassOut {
            first: 0,
            m: &mut self.m_diag,
            f: &mut self.f_nc,
            x: &mut self.xdot,
            l: &mut self.lambda[..rpd * n],
            b: &mut self.paper.track_b,
            u: &mut self.inputs,
        };
        let ok = run_pass(&self.parallel, &inp, out);
        if !ok {
            return Ok(false);
        }
        self.paper.per_drone = rpd;
        self.paper.split = true;
        // A refused subsystem: the general path gives the error in the full system's terms.
        let Ok(sub_stats) = self.solve_coupled(drones, params, s, rpd) else {
            return Ok(false);
        };
        let uncoupled = n - self.paper.members.len();
        let mut st = sub_stats;
        // The closed-form drones' columns are lone components (or free yaw columns).
        st.components += uncoupled * rpd;
        st.free_columns += if rpd == 3 { uncoupled } else { 0 };
        st.largest_component = st.largest_component.max(usize::from(uncoupled > 0));
        self.last_solve = st;
        self.stats = StepStats {
            tracking_rows: rpd * n,
            collision_rows,
            obstacle_rows,
            active_pairs: self.pairs.len(),
            ..Default::default()
        };
        Ok(true)
    }

    /// The drones the coupling rows touch: `members` (increasing) and their `slot`s.
    fn mark_coupled(&mut self, n: usize) {
        let p = &mut self.paper;
        p.slot.clear();
        p.slot.resize(n, FREE);
        for r in &self.pair_rows {
            for e in 0..r.len as usize {
                p.slot[r.col[e] as usize / 4] = 0;
            }
        }
        p.members.clear();
        for (i, sl) in p.slot.iter_mut().enumerate() {
            if *sl != FREE {
                *sl = p.members.len() as u32;
                p.members.push(i as u32);
            }
        }
    }

    /// The subsystem of the coupled drones: gathered, solved, and its `ẋ`, `λ` and `u`
    /// scattered back. Returns the solver's counters (default ones if no drone is coupled).
    fn solve_coupled(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
        s: &LawSettings,
        rpd: usize,
    ) -> Result<SolveStats, LawError> {
        let p = &mut self.paper;
        let q = p.members.len();
        let n = drones.len();
        if q == 0 {
            let key = (n, rpd);
            let same = p.last_empty == Some(key);
            p.last_empty = Some(key);
            return Ok(SolveStats {
                reused_structure: same,
                ..Default::default()
            });
        }
        p.last_empty = None;
        p.sub_m.clear();
        p.sub_f.clear();
        p.sub_x.clear();
        p.sub_rows.clear();
        for (t, &i) in p.members.iter().enumerate() {
            let i = i as usize;
            p.sub_m.extend_from_slice(&self.m_diag[4 * i..4 * i + 4]);
            p.sub_f.extend_from_slice(&self.f_nc[4 * i..4 * i + 4]);
            p.sub_x.extend_from_slice(&self.xdot[4 * i..4 * i + 4]);
            for a in 0..rpd {
                let b = p.track_b[rpd * i + a];
                p.sub_rows
                    .push(Row::single((4 * t + a) as u32, 1.0, b, s.alpha));
            }
        }
        for r in &self.pair_rows {
            let mut sr = *r;
            for e in 0..r.len as usize {
                let c = r.col[e];
                sr.col[e] = 4 * p.slot[c as usize / 4] + c % 4;
            }
            p.sub_rows.push(sr);
        }
        p.sub_l.resize(p.sub_rows.len(), 0.0);
        p.sub_fc.resize(4 * q, 0.0);
        let stats = self
            .solver
            .solve(&p.sub_m, &p.sub_f, &p.sub_rows, &mut p.sub_x, &mut p.sub_l)
            .map_err(LawError::Kkt)?;
        self.solver
            .control_force(
                &p.sub_m,
                &p.sub_f,
                &p.sub_rows,
                &p.sub_x,
                &p.sub_l,
                &mut p.sub_fc,
            )
            .map_err(LawError::Kkt)?;
        for (t, &i) in p.members.iter().enumerate() {
            let i = i as usize;
            self.xdot[4 * i..4 * i + 4].copy_from_slice(&p.sub_x[4 * t..4 * t + 4]);
            self.lambda[rpd * i..rpd * i + rpd].copy_from_slice(&p.sub_l[rpd * t..rpd * t + rpd]);
            let fc = &p.sub_fc[4 * t..4 * t + 4];
            let f = Vector3::new(fc[0], fc[1], fc[2]);
            self.inputs[i] = input_from_control_force(&drones[i], &params[i], f, fc[3]);
        }
        let tracking = rpd * n;
        self.lambda[tracking..].copy_from_slice(&p.sub_l[rpd * q..]);
        Ok(stats)
    }

    /// The tick's rows in the order of the full system, for [`SwarmLaw::rows`] after a tick
    /// of the closed-form path: the tracking rows, then the coupling rows.
    pub(super) fn split_rows(&self) -> Vec<Row> {
        let (rpd, alpha) = (self.paper.per_drone, self.settings().alpha);
        let tracking = self.paper.track_b.iter().enumerate().map(|(t, &b)| {
            let col = 4 * (t / rpd) + t % rpd;
            Row::single(col as u32, 1.0, b, alpha)
        });
        let coupling = self.pair_rows.iter().map(|&r| Row::from(r));
        tracking.chain(coupling).collect()
    }
}

/// The per-drone pass over all drones: on this thread, or in chunks on the law's pool when the
/// swarm is large enough. Each chunk writes its own drones' slots; the validity flags are
/// combined by `&`, which does not depend on the order.
fn run_pass(par: &Parallel, inp: &PassIn, out: PassOut) -> bool {
    let n = out.u.len();
    let Some(pool) = par.pool_for(n) else {
        return drone_pass(inp, out);
    };
    let rpd = inp.per_drone;
    // A few chunks per thread, so that a thread slowed by another job does not hold the rest.
    let chunk = n.div_ceil(4 * par.threads()).max(1);
    let PassOut {
        m, f, x, l, b, u, ..
    } = out;
    pool.install(|| {
        m.par_chunks_mut(4 * chunk)
            .zip(f.par_chunks_mut(4 * chunk))
            .zip(x.par_chunks_mut(4 * chunk))
            .zip(l.par_chunks_mut(rpd * chunk))
            .zip(b.par_chunks_mut(rpd * chunk))
            .zip(u.par_chunks_mut(chunk))
            .enumerate()
            .map(|(k, (((((m, f), x), l), b), u))| {
                let o = PassOut {
                    first: k * chunk,
                    m,
                    f,
                    x,
                    l,
                    b,
                    u,
                };
                drone_pass(inp, o)
            })
            .reduce(|| true, |a, b| a & b)
    })
}
