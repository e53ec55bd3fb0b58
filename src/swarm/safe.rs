//! Safe mode: separation that holds, no deadlock, no chatter, and the flight envelope in the same
//! solve. Paper mode (no `[collision]`/`[envelope]`, or `model = "paper-cuboid"` without
//! `[envelope]`) never enters this module, so the paper's figures stay bit for bit.
//!
//! One tick of [`SwarmLaw`] in safe mode: **an active-set iteration of eq. 12 solves**, warm
//! started from the last tick's set, bounded by `[collision] max_solves` (step 7):
//! 1. `M`, `f_nc` (eq. 20/21) as in paper mode;
//! 2. candidate pairs from the grid, within the **barrier's own reach**
//!    ([`collision::barrier_reach`]): the distance below which a pair closing at its speed,
//!    acceleration and jerk could switch its separation row on, from the Baumgarte gains
//!    (`braking_time_s` replaces it by `d_safe + t·v` when given); the grid searches the reach
//!    of the swarm's largest relative speed, acceleration and jerk, or above 256 drones a reach
//!    per drone (`safe/candidates/search.rs`, pairs in the all-pairs loop's order), and a
//!    square-root-free superset of the per-pair test drops most of its pairs before that test
//!    (`safe/candidates.rs`; the same rows in the same order). A pair outside it cannot need
//!    its row, so the row is on in time for the barrier's stable response to stop the pair
//!    outside `d_safe` — as long as that braking fits the envelope, which
//!    [`super::feasibility`] checks for the leader plans at load. The keep-right [`sidestep`]
//!    shifts the tracking targets of pairs that must pass each other;
//! 3. tracking rows (eq. 22, 26) with `α_t = control.alpha`, and from them the tracking-only
//!    predictor `s⁰ = (α_t f_nc + b̂)/(α_t m + 1)` per axis (eq. 12 with those rows alone);
//! 4. separation rows ([`collision`]) with `α_c = α_t / priority_c` and `b`
//!    capped at `max_snap` ([`collision::limited_row`]). A candidate row is on when
//!    * it pushed apart last tick (λ < 0), or
//!    * the tracking-only `s⁰` violates it — unless the row *pulled* (λ > 0) when last on and has
//!      been off since: in a crowd `s⁰` (the paper's gains ask for ~10⁴ m/s⁴) is far from the
//!      real command, and rows it switched on were over-satisfied by their neighbours and then
//!      pulled pairs together as soft equalities (a drone flipped to 72°), or
//!    * it was off last tick and the last command violates it (`s⁰` alone missed pairs the crowd
//!      pushed together: 0.6 m apart with d_safe = 6 m, then divergence). Not for rows that were
//!      on: an on row's own soft-equality solution violates it as soon as `b` grows, which
//!      latched pulling rows on and left the swap ring 0.9 m short of its goals, or
//!    * (contact hysteresis) it was on, pulled by less than `contact_hysteresis` (`α_c λ`), and
//!      joins two drones of one formation within 2 % of `d_safe` (they end at rest in contact,
//!      where λ hovers around 0);
//! 5. envelope rows ([`envelope`]) with `α_e = α_t / priority_e`, switched on
//!    when the *last tick's command* violates them (or they pushed last tick), tilt gated to
//!    `θ > θ_max − gate`, at most two (non-collinear) of tilt/p/q per drone. Measured: with the
//!    tracking-only `s⁰` as their predictor the envelope rows switched on where the separation
//!    rows had already changed the command, drove drones to their limits and diverged in 17 of
//!    20 swap runs with 0.3 m start offsets; with the last command, none did;
//! 6. eq. 12, `u = −B⁻¹Aᵀλ`; the signs of the multipliers decide which rows may stay on;
//! 7. **active-set iteration** (`[collision] release_pulling`, on by default): after each
//!    solve, rows that only a predictor switched on (not pushing last tick, not held by the
//!    contact hysteresis) and that *pull* (λ > 0: the row holds the command back to its boundary
//!    instead of pushing it off) are released, and candidate separation rows and envelope rows
//!    that are off but violated by the new command are switched on (attitude rows only where
//!    they fit step 5's rule of two); eq. 12 is solved again (on the drones coupled to a row
//!    that changed, `safe/resolve.rs`: the same bits as a full solve) until the set is a
//!    fixed point or `max_solves` (64) solves ran. The last tick's set is the warm start (rows
//!    that pushed stay on), so most ticks take one solve. A released separation row is only
//!    asked for again by the last command next tick (step 4). The stats count the solves
//!    ([`StepStats::solves`]), the off rows still violated after the last one
//!    ([`StepStats::violated_rows`] and [`StepStats::violated_envelope_rows`], 0 at a fixed
//!    point) and the on rows' shortfall (the rows are
//!    regularized by `α_c`). Measured before the iteration, with one release and a second solve:
//!    in the Table I crush (80 drones onto one leader, d_safe = 0.4 m) one solve let a pulling
//!    separation row and its neighbours and envelope rows switch on and off in turn (multipliers
//!    1e10, 3 of 20 seeds diverged); the release fixed it. In the 100-drone show transition
//!    (3 m grid, each drone to a random slot 10 m up, 3 m/s) the former fixed reach
//!    (`d_safe + 1 s · v`, 7.5 m at 6 m/s closing; the row wants to switch on at 11.4 m) let 21
//!    pairs inside d_safe (0.655 m closest); with the barrier's reach and the iteration it
//!    keeps 1.500 m.
//!
//! Priorities are therefore per-row regularizations: envelope > separation > tracking. Where
//! the envelope cannot deliver what the rows ask (a plan beyond the feasibility check, or a crowd
//! pushing one drone from several sides) the envelope wins; the sweeps measure how far the law
//! gets.

// Per-axis loops index several arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::Vector3;

use crate::ggplc::Row;
use crate::leader::LeaderState;
use crate::model::quadrotor::f_nc;
use crate::model::{Kinematics, Params};

use super::collision::{self, CollisionModel, CollisionSettings};
use super::envelope::{self, EnvKind, EnvRow, EnvelopeSettings};
use super::sidestep::{self, SidestepSettings};
use super::{active_set, neighbors, LawError, LawSettings, Obstacle, StepStats, SwarmLaw};

mod active_rows;
mod candidates;
mod resolve;
mod settings;

use active_rows::{EnvOff, KeyCursor, OffRow};
use candidates::PairFilter;
pub(crate) use settings::{gains_from_raw, section};
pub use settings::{SafeConfigError, SafeSettings};

/// Row keys (class in the top bits) for the "was on and pushing" memory and chatter counting.
const K_SEP: u64 = 1 << 60;
const K_OBS: u64 = 2 << 60;
const K_ENV: u64 = 3 << 60;
const K_CUBOID: u64 = 4 << 60;

/// Rows per class of a tick's keys: `[collision, obstacle, thrust, tilt, rate]`.
fn class_counts(keys: &[u64]) -> [usize; 5] {
    let mut c = [0; 5];
    for k in keys {
        let slot = match k >> 60 {
            x if x == K_SEP >> 60 || x == K_CUBOID >> 60 => 0,
            x if x == K_OBS >> 60 => 1,
            _ => match env_kind_of(*k) {
                Some(kind) if !kind.is_attitude() => 2,
                Some(EnvKind::Tilt) => 3,
                _ => 4,
            },
        };
        c[slot] += 1;
    }
    c
}

/// The kind of an envelope row's key (`K_ENV | drone << 8 | kind`), from its low byte; `None`
/// for a byte that is no kind.
fn env_kind_of(key: u64) -> Option<EnvKind> {
    EnvKind::all().get((key & 0xff) as usize).copied()
}

/// Two attitude rows whose directions have |cos| above this are not both kept.
const ATT_COLLINEAR: f64 = 0.7;

/// The rule of two for a drone's attitude rows: a row of unit direction `u` fits beside the
/// unit directions `kept` of the rows already kept when fewer than two are kept and none has
/// |cos| above [`ATT_COLLINEAR`] with it.
fn fits_beside(kept: &[Vector3<f64>], u: &Vector3<f64>) -> bool {
    kept.len() < 2 && !kept.iter().any(|k| k.dot(u).abs() > ATT_COLLINEAR)
}

/// `a / |a|` (zero stays zero).
fn unit(a: &Vector3<f64>) -> Vector3<f64> {
    a / a.norm().max(1e-300)
}

/// Bits of one drone index in a pair key.
const PAIR_MASK: u64 = (1 << 30) - 1;

fn pair_key(class: u64, i: usize, j: usize) -> u64 {
    class | ((i as u64) << 30) | j as u64
}

/// A row from `(column, value)` entries (≤ 6, distinct columns).
fn row(entries: &[(usize, f64)], b_hat: f64, alpha: f64) -> Row {
    let mut r = Row {
        len: entries.len() as u8,
        col: [0; 6],
        val: [0.0; 6],
        b_hat,
        alpha,
    };
    for (k, (c, v)) in entries.iter().enumerate() {
        r.col[k] = *c as u32;
        r.val[k] = *v;
    }
    r
}

/// The separation row `n·(s_i − s_j) ≥ b` of pair (i, j).
fn separation_pair_row(i: usize, j: usize, n: &Vector3<f64>, b: f64, alpha: f64) -> Row {
    row(
        &[
            (4 * i, n.x),
            (4 * i + 1, n.y),
            (4 * i + 2, n.z),
            (4 * j, -n.x),
            (4 * j + 1, -n.y),
            (4 * j + 2, -n.z),
        ],
        b,
        alpha,
    )
}

fn snap_row(i: usize, a: &Vector3<f64>, b: f64, alpha: f64) -> Row {
    row(
        &[(4 * i, a.x), (4 * i + 1, a.y), (4 * i + 2, a.z)],
        b,
        alpha,
    )
}

/// Drone i's snap in an `ẋ` (4 columns per drone).
fn snap_of(xdot: &[f64], i: usize) -> Vector3<f64> {
    Vector3::new(xdot[4 * i], xdot[4 * i + 1], xdot[4 * i + 2])
}

/// Up to this many drones the candidate pairs come from a plain double loop: on a crowded swarm
/// the hash grid's 27-cell scan costs more (Table I set-up, N = 80 snapshot: 21-36 µs for the
/// grid, 5-8 µs for the loop, whatever the reach).
const BRUTE_FORCE_MAX: usize = 256;

/// An upper bound on the closing speed `|Δv|` of every pair: for any reference `v̄`,
/// `|v_i − v_j| ≤ |v_i − v̄| + |v_j − v̄|`, so the sum of the two largest deviations from the mean
/// velocity bounds all pairs. A formation that flies fast but together keeps it small (the former
/// bound, twice the largest speed, made every pair of the Table I swarm a candidate in flight).
fn closing_speed_bound(drones: &[Kinematics]) -> f64 {
    relative_bound(drones, |d| d.v)
}

/// [`closing_speed_bound`] of any vector of the drones (velocity, acceleration, jerk).
fn relative_bound(drones: &[Kinematics], x: impl Fn(&Kinematics) -> Vector3<f64>) -> f64 {
    if drones.len() < 2 {
        return 0.0;
    }
    let mean = drones.iter().map(&x).sum::<Vector3<f64>>() / drones.len() as f64;
    let (mut d1, mut d2) = (0.0f64, 0.0f64);
    for d in drones {
        let e = (x(d) - mean).norm();
        if e > d1 {
            d2 = d1;
            d1 = e;
        } else if e > d2 {
            d2 = e;
        }
    }
    d1 + d2
}

/// The grid's reach in sphere mode: the candidate distance of the swarm's largest relative
/// speed, acceleration and jerk, or the sidestep's reach if larger.
fn sphere_reach(
    drones: &[Kinematics],
    col: &CollisionSettings,
    sidestep: Option<&SidestepSettings>,
) -> Vector3<f64> {
    let side = sidestep.map_or(0.0, |x| x.reach);
    let bound = [
        closing_speed_bound(drones),
        relative_bound(drones, |d| d.a),
        relative_bound(drones, |d| d.j),
    ];
    // Margin: the pair test below computes the closing motion with its own round-off.
    Vector3::repeat(col.reach_bound(bound).max(side) * (1.0 + 1e-9) + 1e-9)
}

/// Buffers and memory of safe mode, kept in the law between ticks.
#[derive(Debug, Default, Clone)]
pub(crate) struct SafeState {
    /// Leader index of every drone, if the driver told us; otherwise equal targets = same leader.
    pub groups: Option<Vec<usize>>,
    pred: Vec<Vector3<f64>>,
    shift: Vec<Vector3<f64>>,
    f_ut: Vec<Vector3<f64>>,
    /// Key of every non-tracking row of this tick (parallel to `rows[tracking_rows..]`).
    keys: Vec<u64>,
    /// Rows that pushed (λ < 0) last tick, sorted.
    pushing: Vec<u64>,
    /// Separation/obstacle rows that pulled (λ > 0) when last on and have been off since, sorted:
    /// only the last command may switch them on again (module docs).
    blocked: Vec<u64>,
    blocked_next: Vec<u64>,
    weak: Vec<u64>,
    active: Vec<u64>,
    active_prev: Vec<u64>,
    att: Vec<(EnvRow, f64)>,
    /// Per non-tracking row (parallel to `keys`): switched on by a predictor alone (not pushing
    /// last tick, not held by the contact hysteresis).
    pred_on: Vec<bool>,
    /// Drone count of the last tick (the last `ẋ` is a predictor only for the same swarm).
    prev_n: usize,
    /// Candidate separation rows that are off (the iteration switches on those the command
    /// violates).
    off: Vec<OffRow>,
    /// Envelope rows that are off (the iteration switches on those the command violates).
    env_off: Vec<EnvOff>,
    /// The drones' `p, v, a, j`, packed for the candidate pre-filter.
    packed: Vec<candidates::Packed>,
    /// The pairs that may lie within the sidestep's reach, in the candidates' order.
    side_pairs: Vec<(u32, u32)>,
    /// The pair search with a reach per drone.
    search: candidates::search::RadiusSearch,
    /// The active-set iteration's re-solves on the drones whose rows changed.
    pub(super) partial: resolve::Partial,
}

impl SwarmLaw {
    /// Tell the law which leader every drone tracks (sidestep never acts within a group).
    pub fn set_leader_groups(&mut self, leader_of: &[usize]) {
        self.safe.groups = Some(leader_of.to_vec());
    }

    /// The shifted tracking targets' offsets of the last tick (sidestep), one per drone.
    pub fn sidestep_shifts(&self) -> &[Vector3<f64>] {
        &self.safe.shift
    }

    /// The tracking-only predictor `s⁰` of the last tick, one per drone.
    pub fn predictor(&self) -> &[Vector3<f64>] {
        &self.safe.pred
    }

    /// Re-solve only the drones whose rows changed in the active-set iteration (`true`, the
    /// default; `safe/resolve.rs`), or the whole swarm on every solve (`false`). Both give the
    /// same bits; the full re-solve is the reference of the tests.
    pub fn set_partial_resolves(&mut self, on: bool) {
        self.safe.partial.set_enabled(on);
    }

    /// One safe-mode tick (module docs, steps 1-7).
    pub(super) fn step_safe(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
        targets: &[LeaderState],
        obstacles: &[Obstacle],
        s: &LawSettings,
        safe: &SafeSettings,
    ) -> Result<(), LawError> {
        let n = drones.len();
        self.dynamics_terms(drones, params);
        let col = &safe.collision;
        let alpha_c = s.alpha / col.priority;
        let sphere = col.model == CollisionModel::Sphere;

        // The sidestep never acts within one formation: with a single group it is skipped.
        let one_group = (1..n).all(|i| same_group(&self.safe.groups, targets, n, 0, i));
        let sidestep = col.sidestep.as_ref().filter(|_| sphere && !one_group);
        self.candidate_pairs(drones, s, col, sidestep);
        self.keep_right_shifts(drones, targets, sidestep);
        let tracking_rows = self.tracking_rows(drones, targets, s);

        // The last tick's command is a predictor only for the same swarm.
        let have_prev = self.xdot.len() == 4 * n && self.safe.prev_n == n;
        let st = &mut self.safe;
        st.keys.clear();
        st.pred_on.clear();
        st.blocked_next.clear();
        st.off.clear();
        st.env_off.clear();
        self.pairs.clear();
        if sphere {
            self.separation_rows(drones, targets, col, alpha_c, have_prev);
        } else {
            self.cuboid_rows(drones, s, col, alpha_c);
        }
        self.obstacle_rows(drones, obstacles, s, col, alpha_c, have_prev);
        if let Some(env) = &safe.envelope {
            self.envelope_rows(drones, params, env, s.alpha / env.priority, have_prev);
        }

        // Eq. 12.
        self.safe.partial.begin_tick(n);
        self.solve_full()?;

        // The active-set iteration (module docs, step 7).
        let alpha_e = safe
            .envelope
            .as_ref()
            .map_or(s.alpha, |e| s.alpha / e.priority);
        let (solves, released_rows, partial_solves) =
            self.iterate_active_set(tracking_rows, alpha_c, alpha_e, col)?;
        let (violated_rows, row_shortfall) = self.separation_residuals(tracking_rows);
        let violated_envelope_rows = self.envelope_residuals();
        if sphere {
            self.pairs_from_keys();
        }
        let lambda = &self.lambda[tracking_rows..];
        let set_changes = self
            .safe
            .remember(lambda, alpha_c, col.contact_hysteresis, n);

        let [collision_rows, obstacle_rows, thrust_rows, tilt_rows, rate_rows] =
            class_counts(&self.safe.keys);
        self.controls_from_lambda(drones, params)?;
        self.stats = StepStats {
            tracking_rows,
            collision_rows,
            obstacle_rows,
            active_pairs: self.pairs.len(),
            envelope_rows: thrust_rows + tilt_rows + rate_rows,
            thrust_rows,
            tilt_rows,
            rate_rows,
            set_changes,
            released_rows,
            solves,
            partial_solves,
            violated_rows,
            violated_envelope_rows,
            row_shortfall,
        };
        Ok(())
    }

    /// Step 1: `M` and `f_nc` (eq. 20/21) as in paper mode; clears the tick's rows.
    fn dynamics_terms(&mut self, drones: &[Kinematics], params: &[Params]) {
        let st = &mut self.safe;
        self.rows.clear();
        self.pair_rows.clear();
        self.m_diag.clear();
        self.f_nc.clear();
        st.f_ut.clear();
        for (k, par) in drones.iter().zip(params) {
            let (f_ut, yaw) = f_nc(k, par); // eq. 20
            self.m_diag
                .extend_from_slice(&[par.mass, par.mass, par.mass, par.inertia.z]);
            self.f_nc.extend_from_slice(&[f_ut.x, f_ut.y, f_ut.z, yaw]);
            st.f_ut.push(f_ut);
        }
    }

    /// Step 2: candidate pairs. Spheres: a superset of the pairs within the barrier's reach (and
    /// the sidestep's), from the search with a reach per drone above [`BRUTE_FORCE_MAX`] drones
    /// (`safe/candidates/search.rs`), else (or where it declines) from the swarm-wide reach; then the
    /// pre-filter. The paper's cuboids: Chebyshev distance below `r`.
    fn candidate_pairs(
        &mut self,
        drones: &[Kinematics],
        s: &LawSettings,
        col: &CollisionSettings,
        sidestep: Option<&SidestepSettings>,
    ) {
        self.positions.clear();
        self.positions.extend(drones.iter().map(|d| d.p));
        let sphere = col.model == CollisionModel::Sphere;
        if !sphere {
            self.grid_pairs(s.r);
            return;
        }
        let st = &mut self.safe;
        candidates::pack(drones, &mut st.packed);
        let filter = PairFilter::new(col, sidestep);
        let reach = sphere_reach(drones, col, sidestep);
        let searched = drones.len() > BRUTE_FORCE_MAX
            && st
                .search
                .pairs(&filter, &st.packed, reach.x, &mut self.candidates);
        if !searched {
            self.grid_pairs(reach);
        }
        // Most of the pairs within the reach are far from their own: drop them before the
        // exact test (a superset of it, same order), see `candidates`.
        let st = &mut self.safe;
        let found = self.candidates.len();
        filter.split(&st.packed, &mut self.candidates, &mut st.side_pairs);
        if searched {
            st.search.sort(drones.len(), &mut self.candidates);
            st.search.sort(drones.len(), &mut st.side_pairs);
        }
        tracing::trace!(
            searched,
            found,
            kept = self.candidates.len(),
            sidestep = st.side_pairs.len(),
            "safe: candidate pairs"
        );
    }

    /// The pairs within Chebyshev distance `reach` of each other: the all-pairs loop up to
    /// [`BRUTE_FORCE_MAX`] drones (lexicographic order), else the grid.
    fn grid_pairs(&mut self, reach: Vector3<f64>) {
        if self.positions.len() <= BRUTE_FORCE_MAX {
            self.candidates.clear();
            neighbors::all_pairs(&self.positions, reach, &mut self.candidates);
        } else {
            self.grid
                .pairs_within(&self.positions, reach, &mut self.candidates);
        }
    }

    /// Step 2, keep-right sidestep: the tracking-target shift of every drone (zero without it).
    fn keep_right_shifts(
        &mut self,
        drones: &[Kinematics],
        targets: &[LeaderState],
        sidestep: Option<&SidestepSettings>,
    ) {
        let n = drones.len();
        let st = &mut self.safe;
        st.shift.clear();
        st.shift.resize(n, Vector3::zeros());
        let Some(side) = sidestep else {
            return;
        };
        // The pairs within the sidestep's reach (`pair_shift` is an exact zero for the others).
        for &(i, j) in &st.side_pairs {
            let (i, j) = (i as usize, j as usize);
            if same_group(&st.groups, targets, n, i, j) {
                continue;
            }
            let sh = sidestep::pair_shift(
                side,
                &drones[i].p,
                &drones[j].p,
                &targets[i].p[0],
                &targets[j].p[0],
            );
            st.shift[i] += sh;
            st.shift[j] -= sh;
        }
        for x in &mut st.shift {
            let m = x.norm();
            if m > side.rho {
                *x *= side.rho / m;
            }
        }
    }

    /// Step 3: tracking rows (eq. 22, 26) and the tracking-only predictor s⁰ (eq. 12 with them
    /// alone). Returns the number of tracking rows (they come first).
    fn tracking_rows(
        &mut self,
        drones: &[Kinematics],
        targets: &[LeaderState],
        s: &LawSettings,
    ) -> usize {
        let alpha_t = s.alpha;
        let st = &mut self.safe;
        st.pred.clear();
        for (i, (k, l)) in drones.iter().zip(targets).enumerate() {
            let target = l.p[0] + st.shift[i];
            let e = [k.p - target, k.v - l.p[1], k.a - l.p[2], k.j - l.p[3]];
            let mut pred = Vector3::zeros();
            for a in 0..3 {
                let b_hat = l.p[4][a]
                    + s.tracking
                        .stabilized([e[0][a], e[1][a], e[2][a], e[3][a]], 0.0);
                self.rows.push(row(&[(4 * i + a, 1.0)], b_hat, alpha_t));
                pred[a] =
                    (alpha_t * self.f_nc[4 * i + a] + b_hat) / (alpha_t * self.m_diag[4 * i] + 1.0);
            }
            st.pred.push(pred);
            if let Some(kr) = s.yaw_damping {
                self.rows
                    .push(row(&[(4 * i + 3, 1.0)], -kr * k.w.z, alpha_t));
            }
        }
        self.rows.len()
    }

    /// Step 4: the sphere separation rows that are on; the other candidates become off rows.
    fn separation_rows(
        &mut self,
        drones: &[Kinematics],
        targets: &[LeaderState],
        col: &CollisionSettings,
        alpha_c: f64,
        have_prev: bool,
    ) {
        let n = drones.len();
        let st = &mut self.safe;
        let mut pushing_c = KeyCursor::new(&st.pushing);
        let mut was_on_c = KeyCursor::new(&st.active_prev);
        let mut blocked_c = KeyCursor::new(&st.blocked);
        let mut weak_c = KeyCursor::new(&st.weak);
        for &(i, j) in &self.candidates {
            let (iu, ju) = (i as usize, j as usize);
            let d = collision::relative(&drones[iu], &drones[ju]);
            let Some(dist) = col.candidate(&d) else {
                continue;
            };
            let r = collision::limited_row_at(&d, dist, col.d_safe, &col.gains, col.max_snap);
            let key = pair_key(K_SEP, iu, ju);
            let pushing = pushing_c.contains(key);
            // Two predictors: tracking alone (s⁰) and the last tick's command (what the other
            // rows made of tracking; s⁰ alone missed pairs that the crowd pushed together).
            // The last command only for rows that were off: an on row's own (soft equality)
            // solution violates it again as soon as b grows, latching a pulling row on.
            let was_on = was_on_c.contains(key);
            let blocked = blocked_c.contains(key);
            let last =
                (have_prev && !was_on).then(|| snap_of(&self.xdot, iu) - snap_of(&self.xdot, ju));
            // Contact hysteresis: two drones of one formation (same leader) end at rest in
            // contact, where λ hovers around 0; such a row stays on while it pulls weakly.
            let keep = was_on
                && same_group(&st.groups, targets, n, iu, ju)
                && r.dist < col.d_safe * (1.0 + collision::CONTACT_BAND)
                && weak_c.contains(key);
            let on = pushing
                || keep
                || (!blocked && collision::switch_on(&r, &(st.pred[iu] - st.pred[ju]), false))
                || last.is_some_and(|x| collision::switch_on(&r, &x, false));
            if !on {
                if blocked {
                    st.blocked_next.push(key);
                }
                st.off.push(OffRow {
                    i: iu,
                    j: ju,
                    n: r.n,
                    b: r.b,
                    key,
                });
                continue;
            }
            self.rows
                .push(separation_pair_row(iu, ju, &r.n, r.b, alpha_c));
            st.keys.push(key);
            st.pred_on.push(!pushing && !keep);
            self.pairs.push((i, j));
        }
    }

    /// Step 4 with the paper's cuboid rows (eq. 23-26) at the collision priority.
    fn cuboid_rows(
        &mut self,
        drones: &[Kinematics],
        s: &LawSettings,
        col: &CollisionSettings,
        alpha_c: f64,
    ) {
        let (st, rows) = (&mut self.safe, &mut self.rows);
        active_set::cuboid_rows(
            &self.candidates,
            &self.positions,
            drones,
            &s.r,
            &col.gains,
            &mut self.pairs,
            |i, j, a, b_hat| {
                let (i, j) = (i as usize, j as usize);
                rows.push(row(&[(4 * i + a, 1.0), (4 * j + a, -1.0)], b_hat, alpha_c));
                st.keys.push(pair_key(K_CUBOID, i, 4 * j + a));
                st.pred_on.push(false);
            },
        );
    }

    /// Obstacles (lost vehicles, constant velocity): the separation rows on the live drone only.
    fn obstacle_rows(
        &mut self,
        drones: &[Kinematics],
        obstacles: &[Obstacle],
        s: &LawSettings,
        col: &CollisionSettings,
        alpha_c: f64,
        have_prev: bool,
    ) {
        let sphere = col.model == CollisionModel::Sphere;
        let st = &mut self.safe;
        for (o_idx, o) in obstacles.iter().enumerate() {
            for (i, k) in drones.iter().enumerate() {
                let d = [k.p - o.p, k.v - o.v, k.a, k.j];
                if sphere {
                    let Some(dist) = col.candidate(&d) else {
                        continue;
                    };
                    let r =
                        collision::limited_row_at(&d, dist, col.d_safe, &col.gains, col.max_snap);
                    let key = pair_key(K_OBS, o_idx, i);
                    let pushing = st.pushing.binary_search(&key).is_ok();
                    let was_on = st.active_prev.binary_search(&key).is_ok();
                    let last = (have_prev && !was_on).then(|| snap_of(&self.xdot, i));
                    if collision::switch_on(&r, &st.pred[i], pushing)
                        || last.is_some_and(|x| collision::switch_on(&r, &x, false))
                    {
                        self.rows.push(snap_row(i, &r.n, r.b, alpha_c));
                        st.keys.push(key);
                        st.pred_on.push(!pushing);
                    }
                } else if active_set::cuboid_active(&d[0], &s.r) {
                    for a in 0..3 {
                        let c = active_set::branch_target(d[0][a], s.r[a]);
                        let b_hat = col
                            .gains
                            .stabilized([d[0][a], d[1][a], d[2][a], d[3][a]], c);
                        self.rows.push(row(&[(4 * i + a, 1.0)], b_hat, alpha_c));
                        st.keys.push(pair_key(K_OBS, o_idx, 4 * i + a));
                        st.pred_on.push(false);
                    }
                }
            }
        }
    }

    /// Step 5: envelope rows, switched on when the last tick's command violates them (or they
    /// pushed last tick); at most two attitude rows per drone ([`keep_attitude_rows`]).
    fn envelope_rows(
        &mut self,
        drones: &[Kinematics],
        params: &[Params],
        env: &EnvelopeSettings,
        alpha_e: f64,
        have_prev: bool,
    ) {
        let st = &mut self.safe;
        for (i, (k, par)) in drones.iter().zip(params).enumerate() {
            let f_ut = &st.f_ut[i];
            // Envelope predictor: the last tick's command (what separation and the envelope
            // made of tracking). The tracking-only s⁰ asks for far more than the drone will
            // get once separation rows act: with it, rows switched on wrongly, drove the
            // drone to its limits and diverged with 0.3 m start offsets.
            let prev = if have_prev {
                snap_of(&self.xdot, i)
            } else {
                st.pred[i]
            };
            let key = |kind: EnvKind| K_ENV | ((i as u64) << 8) | kind as u64;
            // Violation of a row by the predictors (> 0: violated), normalized by |a|.
            let on = |r: &EnvRow, pushing: &[u64]| {
                let v = r.b - r.a.dot(&prev);
                (v > 0.0 || pushing.binary_search(&key(r.kind)).is_ok())
                    .then(|| v / r.a.norm().max(1e-12))
            };
            if let Some(t) = env.thrust_mg {
                let mg = par.mass * par.g;
                for r in
                    envelope::thrust_rows(k, par, f_ut, [t[0] * mg, t[1] * mg], env.thrust_gains)
                {
                    if on(&r, &st.pushing).is_some() {
                        self.rows.push(snap_row(i, &r.a, r.b, alpha_e));
                        st.keys.push(key(r.kind));
                        st.pred_on
                            .push(st.pushing.binary_search(&key(r.kind)).is_err());
                    } else {
                        st.env_off.push(EnvOff::of_env(i, &r, key(r.kind)));
                    }
                }
            }
            st.att.clear();
            if let Some(tmax) = env.tilt_max {
                let tilt = k.axes[2].z.clamp(-1.0, 1.0).acos();
                if tilt > tmax - env.tilt_gate {
                    let r = envelope::tilt_row(k, par, f_ut, tmax, env.tilt_gains);
                    if on(&r, &st.pushing).is_some() {
                        // The tilt row ranks first.
                        st.att.push((r, f64::INFINITY));
                    } else {
                        st.env_off.push(EnvOff::of_env(i, &r, key(r.kind)));
                    }
                }
            }
            if let Some(w) = env.rate_max {
                for r in envelope::rate_rows(k, par, f_ut, w, env.rate_gain) {
                    match on(&r, &st.pushing) {
                        Some(v) => st.att.push((r, v)),
                        None => st.env_off.push(EnvOff::of_env(i, &r, key(r.kind))),
                    }
                }
            }
            keep_attitude_rows(&mut st.att, |r| {
                st.env_off.push(EnvOff::of_env(i, &r, key(r.kind)))
            });
            for (r, _) in st.att.iter() {
                self.rows.push(snap_row(i, &r.a, r.b, alpha_e));
                st.keys.push(key(r.kind));
                st.pred_on
                    .push(st.pushing.binary_search(&key(r.kind)).is_err());
            }
        }
    }

    /// The active pairs from the separation keys (the iteration appends and removes rows in any
    /// order).
    fn pairs_from_keys(&mut self) {
        self.pairs.clear();
        self.pairs.extend(
            self.safe
                .keys
                .iter()
                .filter(|k| *k >> 60 == K_SEP >> 60)
                .map(|k| (((k >> 30) & PAIR_MASK) as u32, (k & PAIR_MASK) as u32)),
        );
    }
}

/// Whether drones i and j fly in one formation: the same leader if the driver told us (for this
/// swarm of `n`), else equal targets.
fn same_group(
    groups: &Option<Vec<usize>>,
    targets: &[LeaderState],
    n: usize,
    i: usize,
    j: usize,
) -> bool {
    match groups {
        Some(g) if g.len() == n => g[i] == g[j],
        _ => targets[i] == targets[j],
    }
}

/// At most two of tilt/p/q (they all lie in span(x_B, y_B)), and only rows that are not nearly
/// collinear with one already kept (a tilt in pitch makes the tilt row parallel to the q rows):
/// in rank order, tilt first, then by violation.
/// `dropped` gets each row left out.
fn keep_attitude_rows(att: &mut Vec<(EnvRow, f64)>, mut dropped: impl FnMut(EnvRow)) {
    att.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut kept: [Vector3<f64>; 2] = [Vector3::zeros(); 2];
    let mut n_kept = 0;
    att.retain(|(r, _)| {
        let u = unit(&r.a);
        if !fits_beside(&kept[..n_kept], &u) {
            dropped(*r);
            return false;
        }
        kept[n_kept] = u;
        n_kept += 1;
        true
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_rest() -> Kinematics {
        let z = Vector3::zeros();
        Kinematics {
            p: z,
            v: z,
            a: z,
            j: z,
            axes: [Vector3::x(), Vector3::y(), Vector3::z()],
            w: z,
            ft: 9.8,
            ftd: 0.0,
        }
    }

    #[test]
    fn closing_speed_bound_bounds_every_pair() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for n in [2usize, 3, 10, 40] {
            let drones: Vec<Kinematics> = (0..n)
                .map(|_| {
                    let mut k = at_rest();
                    let common = Vector3::new(5.0, -3.0, 1.0);
                    k.v = common
                        + Vector3::new(
                            rng.gen_range(-1.0..1.0),
                            rng.gen_range(-1.0..1.0),
                            rng.gen_range(-1.0..1.0),
                        );
                    k
                })
                .collect();
            let bound = closing_speed_bound(&drones);
            let mut worst: f64 = 0.0;
            for i in 0..n {
                for j in i + 1..n {
                    worst = worst.max((drones[i].v - drones[j].v).norm());
                }
            }
            assert!(worst <= bound * (1.0 + 1e-12), "n = {n}: {worst} > {bound}");
            // Much tighter than twice the largest speed for a formation flying together.
            let v_max = drones.iter().map(|d| d.v.norm()).fold(0.0, f64::max);
            assert!(bound < 2.0 * v_max, "n = {n}");
        }
        assert_eq!(closing_speed_bound(&[at_rest()]), 0.0);
    }

    /// Above [`BRUTE_FORCE_MAX`] drones the pairs come from the search with a reach per drone
    /// where it pays, else from the swarm-wide grid: under the exact test, the all-pairs loop's
    /// candidates (in its order from the search: checked), and the sidestep gets every pair within its
    /// reach.
    #[test]
    fn large_swarms_get_the_all_pairs_candidates_in_order() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(23);
        let side = candidates::tests::sidestep_settings();
        let cases = [(300usize, true), (1200, true), (1200, false)];
        for ((n, fast), col) in cases.into_iter().zip(candidates::tests::variants()) {
            let mut drones = candidates::tests::swarm(n, &mut rng);
            if fast {
                // A few fast drones set the swarm-wide reach: the search pays.
                for d in drones.iter_mut().step_by(40) {
                    d.v *= 4.0;
                }
            }
            let s = LawSettings {
                alpha: 1e-3,
                tracking: col.gains,
                collision: col.gains,
                r: Vector3::repeat(1.0),
                yaw_damping: None,
            };
            let mut law = SwarmLaw::default();
            law.candidate_pairs(&drones, &s, &col, Some(&side));
            let (mut want, mut near) = (vec![], vec![]);
            for i in 0..n {
                for j in i + 1..n {
                    let d = collision::relative(&drones[i], &drones[j]);
                    let pair = (i as u32, j as u32);
                    if col.candidate(&d).is_some() {
                        want.push(pair);
                    }
                    if d[0].norm() < side.reach {
                        near.push(pair);
                    }
                }
            }
            let exact = |&&(i, j): &&(u32, u32)| {
                col.candidate(&collision::relative(
                    &drones[i as usize],
                    &drones[j as usize],
                ))
                .is_some()
            };
            let mut got: Vec<_> = law.candidates.iter().filter(exact).copied().collect();
            got.sort_unstable();
            assert!(!want.is_empty() && got == want, "n = {n}");
            let within = |&&(i, j): &&(u32, u32)| {
                (drones[i as usize].p - drones[j as usize].p).norm() < side.reach
            };
            let mut got: Vec<_> = law.safe.side_pairs.iter().filter(within).copied().collect();
            got.sort_unstable();
            assert!(!near.is_empty() && got == near, "n = {n}: sidestep pairs");
            // The search ran where it pays (the swarm-wide grid's order is not the all-pairs
            // loop's).
            let sorted = law.candidates.windows(2).all(|w| w[0] < w[1]);
            assert_eq!(sorted, fast, "n = {n}");
        }
    }
}
