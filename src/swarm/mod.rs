//! The swarm's constraints and their assembly into eq. 12 (§III-B to III-E).
//!
//! Column layout: drone `i` owns the four columns `4i..4i+3` of `ẋ = (p⃜_x, p⃜_y, p⃜_z, ṙ)`.
//! Each tick [`SwarmLaw::step`]:
//! 1. builds the three **tracking** rows of every drone (eq. 22, stabilized with β^t, eq. 26);
//! 2. decides the **collision active set** ([`active_set`]) among candidate pairs from a spatial
//!    hash ([`neighbors`]) and builds three rows per active pair (eq. 23-26, β^c), plus rows against
//!    fixed obstacles (lost vehicles) that touch only the live drone's columns;
//! 3. solves the regularized KKT system (eq. 12) with [`crate::ggplc::KktSolver`];
//! 4. returns `u = −B⁻¹Aᵀλ` per drone (closed-form `B⁻¹`, [`crate::model::quadrotor`]).
//!
//! The active set is recomputed from scratch every tick; nothing assumes it is fixed.
//!
//! **Safe mode** ([`safe`]): with a `[collision] model = "sphere"` or an `[envelope]`
//! section ([`safe::SafeSettings::from_config`], handed over by [`SwarmLaw::set_safe`]) the tick
//! takes another path: Euclidean separation rows with one-sided activation
//! ([`collision`]), a keep-right [`sidestep`] against deadlock, flight-envelope rows
//! ([`envelope`]) and per-row priorities (envelope > separation > tracking). Without those
//! sections the paper path below runs unchanged.

// `!(x > y)` is deliberate: it is true for NaN as well. Per-axis loops index several arrays.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

pub mod active_set;
pub mod collision;
pub mod envelope;
pub mod feasibility;
mod gains;
pub mod neighbors;
mod paper;
pub mod safe;
pub mod sidestep;

use nalgebra::Vector3;

pub use paper::{Parallel, PARALLEL_MIN_DRONES};

use crate::config::ControlConfig;
use crate::ggplc::{Baumgarte, KktSolver, PairRow, Row, SolveStats};
use crate::leader::LeaderState;
use crate::model::quadrotor::input_from_control_force;
use crate::model::{Input, Kinematics, Params};

/// Settings of the law (see `[control]` in the config for defaults).
#[derive(Debug, Clone)]
pub struct LawSettings {
    /// α of eq. 12 for every row.
    pub alpha: f64,
    /// β^t of eq. 26.
    pub tracking: Baumgarte,
    /// β^c of eq. 26.
    pub collision: Baumgarte,
    /// Cuboid edge lengths `r` of eq. 23.
    pub r: Vector3<f64>,
    /// Optional first-order yaw-rate row `ṙ = −k r` (the paper leaves yaw free).
    pub yaw_damping: Option<f64>,
}

impl LawSettings {
    pub fn from_config(c: &ControlConfig) -> Self {
        LawSettings {
            alpha: c.alpha,
            tracking: Baumgarte::from_gains(&c.tracking),
            collision: Baumgarte::from_gains(&c.collision),
            r: Vector3::from(c.r),
            yaw_damping: c.yaw_damping,
        }
    }
}

/// A point the swarm must keep clear of (a lost vehicle's propagated position).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
}

/// Counts of one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    pub tracking_rows: usize,
    pub collision_rows: usize,
    pub obstacle_rows: usize,
    pub active_pairs: usize,
    /// Safe mode: envelope rows on (thrust + tilt + rate).
    pub envelope_rows: usize,
    pub thrust_rows: usize,
    pub tilt_rows: usize,
    pub rate_rows: usize,
    /// Safe mode: rows switched on or off since the previous tick (chatter measure).
    pub set_changes: usize,
    /// Safe mode: rows a predictor switched on that pulled and were released by the active-set
    /// iteration (over all its solves).
    pub released_rows: usize,
    /// Safe mode: eq. 12 solves this tick (1 + the active-set iterations).
    pub solves: usize,
    /// Safe mode: of those, the re-solves on the drones whose rows changed (`safe/resolve.rs`).
    pub partial_solves: usize,
    /// Safe mode: off candidate separation rows the final command violates (0: the active-set
    /// iteration reached a fixed point).
    pub violated_rows: usize,
    /// Safe mode: off envelope rows the final command violates (0 at a fixed point, unless an
    /// attitude row did not fit beside the drone's two others).
    pub violated_envelope_rows: usize,
    /// Safe mode: largest shortfall `b − a·s` of an on separation row after the last solve
    /// (m/s⁴; the regularization `α_c` lets an on row fall short by `α_c |λ|`).
    pub row_shortfall: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum LawError {
    #[error("input sizes disagree: {drones} drones, {params} parameter sets, {targets} targets")]
    Sizes {
        drones: usize,
        params: usize,
        targets: usize,
    },
    #[error("drone {0}: thrust {1} N is not positive; B is singular")]
    ZeroThrust(usize, f64),
    #[error("the KKT solve failed: {0:?}")]
    Kkt(crate::ggplc::KktError),
}

/// The GGPLC swarm controller with all its reusable buffers.
#[derive(Default)]
pub struct SwarmLaw {
    pub settings: Option<LawSettings>,
    positions: Vec<Vector3<f64>>,
    /// Safe mode's candidate pairs (its reach changes every tick).
    grid: neighbors::Grid,
    /// Paper mode's candidate pairs, kept between ticks.
    pair_list: neighbors::PairList,
    candidates: Vec<(u32, u32)>,
    pairs: Vec<(u32, u32)>,
    /// Paper mode's rows: tracking, collision and obstacle rows have one or two entries, and
    /// the 48-byte [`PairRow`] halves what the solver's passes over them read.
    pair_rows: Vec<PairRow>,
    /// Safe mode's rows (up to [`crate::ggplc::MAX_ROW_NNZ`] entries: snap and attitude rows).
    rows: Vec<Row>,
    m_diag: Vec<f64>,
    f_nc: Vec<f64>,
    xdot: Vec<f64>,
    lambda: Vec<f64>,
    fc: Vec<f64>,
    inputs: Vec<Input>,
    solver: KktSolver,
    stats: StepStats,
    /// Safe mode (`[collision]`, `[envelope]`, see [`safe`]); `None` = paper mode.
    safe_settings: Option<safe::SafeSettings>,
    safe: safe::SafeState,
    /// Counters of the last KKT solve.
    last_solve: SolveStats,
    /// Paper mode's closed-form drones and coupled subsystem ([`paper`]).
    paper: paper::PaperState,
    /// Threads of paper mode's per-drone pass ([`SwarmLaw::set_threads`]).
    parallel: Parallel,
    /// Paper mode solves every component through the KKT solver ([`SwarmLaw::set_general_path`]).
    general_path: bool,
}

impl SwarmLaw {
    pub fn new(settings: LawSettings) -> Self {
        SwarmLaw {
            settings: Some(settings),
            ..Default::default()
        }
    }

    fn settings(&self) -> &LawSettings {
        // Invariant: `new` is the only public constructor that yields a usable law.
        self.settings
            .as_ref()
            .expect("SwarmLaw::new sets the settings")
    }

    /// One control tick: the command `u_i = (f̈_t, τ_B)` of every drone.
    ///
    /// `targets[i]` is the state of the leader drone `i` tracks (eq. 22).
    pub fn step(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
        targets: &[LeaderState],
        obstacles: &[Obstacle],
    ) -> Result<&[Input], LawError> {
        let n = drones.len();
        if params.len() != n || targets.len() != n {
            return Err(LawError::Sizes {
                drones: n,
                params: params.len(),
                targets: targets.len(),
            });
        }
        if let Some((i, d)) = drones.iter().enumerate().find(|(_, d)| !(d.ft > 0.0)) {
            return Err(LawError::ZeroThrust(i, d.ft));
        }
        let s = self.settings().clone();
        if let Some(safe) = self.safe_settings.clone() {
            self.paper.split = false;
            self.step_safe(drones, params, targets, obstacles, &s, &safe)?;
            return Ok(&self.inputs);
        }
        self.step_paper(drones, params, targets, obstacles, &s)?;
        Ok(&self.inputs)
    }

    /// Switch safe mode on (`Some`) or back to the paper's law (`None`).
    pub fn set_safe(&mut self, safe: Option<safe::SafeSettings>) {
        self.safe_settings = safe;
    }

    /// The law with safe mode set (builder form of [`SwarmLaw::set_safe`]).
    pub fn with_safe(mut self, safe: Option<safe::SafeSettings>) -> Self {
        self.safe_settings = safe;
        self
    }

    /// Safe-mode settings, if on.
    pub fn safe_settings(&self) -> Option<&safe::SafeSettings> {
        self.safe_settings.as_ref()
    }

    /// Eq. 12 on the assembled `M`, `f_nc` and rows: sizes `ẋ` and `λ`, solves, keeps the
    /// solver's counters.
    fn solve_kkt(&mut self) -> Result<(), LawError> {
        let (m, f) = (&self.m_diag, &self.f_nc);
        self.xdot.resize(m.len(), 0.0);
        let (x, l) = (&mut self.xdot, &mut self.lambda);
        let solved = if self.safe_settings.is_some() {
            l.resize(self.rows.len(), 0.0);
            self.solver.solve(m, f, &self.rows, x, l)
        } else {
            l.resize(self.pair_rows.len(), 0.0);
            self.solver.solve(m, f, &self.pair_rows, x, l)
        };
        self.last_solve = solved.map_err(LawError::Kkt)?;
        Ok(())
    }

    /// `f_c = −Aᵀλ` from the last solve ([`KktSolver::control_force`]), then `u = B⁻¹ f_c` per
    /// drone (§III-E).
    fn controls_from_lambda(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
    ) -> Result<(), LawError> {
        // Called right after `solve_kkt` on these rows.
        self.fc.resize(self.m_diag.len(), 0.0);
        let (m, f, x, l) = (&self.m_diag, &self.f_nc, &self.xdot, &self.lambda);
        if self.safe_settings.is_some() && self.safe.partial.last_was_partial() {
            // Partial re-solves use no CG (`safe/resolve.rs`): every component's force is
            // its rows' `−a_k λ_k` in row order, as `control_force` sums it.
            crate::ggplc::kkt::constraint_force(&self.rows, l, &mut self.fc)
        } else if self.safe_settings.is_some() {
            self.solver
                .control_force(m, f, &self.rows, x, l, &mut self.fc)
        } else {
            self.solver
                .control_force(m, f, &self.pair_rows, x, l, &mut self.fc)
        }
        .map_err(LawError::Kkt)?;
        self.inputs.clear();
        for (i, (k, par)) in drones.iter().zip(params).enumerate() {
            let f = Vector3::new(self.fc[4 * i], self.fc[4 * i + 1], self.fc[4 * i + 2]);
            self.inputs
                .push(input_from_control_force(k, par, f, self.fc[4 * i + 3]));
        }
        Ok(())
    }

    pub fn stats(&self) -> StepStats {
        self.stats
    }
    /// Counters of the last tick's KKT solve (components, paths, CG iterations).
    pub fn solve_stats(&self) -> SolveStats {
        self.last_solve
    }
    /// Start CG from the last tick's `ẋ` ([`KktSettings::warm_start`](crate::ggplc::KktSettings::warm_start), on by default). Replaying one
    /// snapshot over and over (a benchmark) must switch it off, or every repeat starts at the
    /// answer.
    pub fn set_warm_start(&mut self, on: bool) {
        self.solver
            .set_settings(self.solver.settings().with_warm_start(on));
    }
    /// Reuse the last tick's factors when the active set's structure is unchanged
    /// ([`KktSettings::reuse_factors`](crate::ggplc::KktSettings::reuse_factors), on by default). A replay of one snapshot must switch it
    /// off too, or every repeat after the first skips the factorization.
    pub fn set_reuse_factors(&mut self, on: bool) {
        self.solver
            .set_settings(self.solver.settings().with_reuse_factors(on));
    }
    /// Keep paper mode's candidate pairs from tick to tick ([`neighbors::PairList`], on by
    /// default). A replay of one snapshot must switch it off, or every repeat after the first
    /// skips the pair search.
    pub fn set_pair_list(&mut self, on: bool) {
        self.pair_list.set_enabled(on);
    }
    /// How many times paper mode's candidate pairs were searched afresh.
    pub fn pair_list_builds(&self) -> u64 {
        self.pair_list.builds()
    }
    /// Replace the KKT solver (its thresholds and paths; tests force CG with it). Keeps the
    /// warm-start setting of the solver handed in.
    pub fn set_solver(&mut self, solver: KktSolver) {
        self.solver = solver;
    }
    /// A copy of the active rows of the last tick, for inspection (paper mode keeps them as
    /// [`PairRow`]s, safe mode as [`Row`]s).
    pub fn rows(&self) -> Vec<Row> {
        if self.paper.split {
            return self.split_rows();
        }
        let paper = self.pair_rows.iter().map(|&r| Row::from(r));
        self.rows.iter().copied().chain(paper).collect()
    }
    /// `ẋ` of the last tick (4 per drone).
    pub fn xdot(&self) -> &[f64] {
        &self.xdot
    }
    pub fn lambda(&self) -> &[f64] {
        &self.lambda
    }
    /// Active collision pairs of the last tick.
    pub fn pairs(&self) -> &[(u32, u32)] {
        &self.pairs
    }
    /// `M` (diagonal) and `f_nc` of the last tick, for comparison with a dense solve.
    pub fn system(&self) -> (&[f64], &[f64]) {
        (&self.m_diag, &self.f_nc)
    }
}
