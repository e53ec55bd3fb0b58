//! The re-solves of the active-set iteration (module docs of [`super`], step 7) on the drones
//! whose rows changed.
//!
//! Eq. 12 splits into independent components: the drones joined by rows that span two of them
//! (separation rows). A pass of the iteration releases and switches on the rows of a few drones;
//! every component without such a drone keeps its rows, masses and `f_nc`, so its `ẋ` and `λ`
//! are already those of a full solve. [`Partial`] solves the others alone: the drones coupled to
//! a changed one, their columns renumbered in drone order (4 per drone) and their rows kept in
//! row order, by a second [`KktSolver`] with the main one's settings. The renumbering keeps
//! every order the solver reads (columns, rows, the drones of a block), so each component is
//! solved by the same operations as in the full solve: bit for bit the same `ẋ` and `λ`
//! (`tests/law_paths.rs` flies both in lockstep). In the 1000-drone random show at 3 m/s, 99 %
//! of the re-solves are partial (14 % less per tick); at 5 m/s most decline, one component
//! holding more than half the swarm in the busy ticks.
//!
//! It declines (the caller solves in full) when the coupled drones are more than half the swarm,
//! or a component was solved by CG in the tick (its control force is `M ẋ − f_nc`, which only
//! the full solve's analysis tells: [`KktSolver::control_force`]).

use crate::ggplc::{KktSettings, KktSolver, Row};

/// Marks no drone / no compact index.
const NONE: u32 = u32::MAX;

/// The buffers of the partial re-solves, kept between ticks (no allocation in the steady state).
#[derive(Debug, Default, Clone)]
pub(in crate::swarm) struct Partial {
    solver: KktSolver,
    /// Per drone: a row of it was released or switched on in this pass.
    changed: Vec<bool>,
    any_changed: bool,
    /// Union–find over the drones (the root is the smallest drone of its component).
    parent: Vec<u32>,
    /// Per root: its component holds a changed drone.
    hot: Vec<bool>,
    /// Per drone: its index in the sub-system, or [`NONE`].
    local: Vec<u32>,
    /// The drones of the sub-system, in order.
    drones: Vec<u32>,
    m: Vec<f64>,
    f: Vec<f64>,
    xdot: Vec<f64>,
    lambda: Vec<f64>,
    rows: Vec<Row>,
    /// The full system's index of every sub-system row.
    row_of: Vec<u32>,
    /// The tick may use partial re-solves (no CG component in its full solves).
    allowed: bool,
    /// Switched off ([`SwarmLaw::set_partial_resolves`](crate::swarm::SwarmLaw::set_partial_resolves)):
    /// every re-solve is a full one.
    disabled: bool,
    /// The tick's last solve was partial: the control force is `−Aᵀλ` over all rows.
    last_partial: bool,
}

impl Partial {
    /// A new tick of `n` drones (before its first solve).
    pub(in crate::swarm) fn begin_tick(&mut self, n: usize) {
        self.allowed = !self.disabled;
        self.last_partial = false;
        self.changed.clear();
        self.changed.resize(n, false);
        self.any_changed = false;
    }

    /// After a full solve; `cg` tells whether it solved a component by CG.
    pub(in crate::swarm) fn after_full_solve(&mut self, cg: bool) {
        self.allowed &= !cg;
        self.last_partial = false;
    }

    /// Partial re-solves on (the default) or off.
    pub(in crate::swarm) fn set_enabled(&mut self, on: bool) {
        self.disabled = !on;
    }

    /// Whether the tick's last solve was a partial one.
    pub(in crate::swarm) fn last_was_partial(&self) -> bool {
        self.last_partial
    }

    /// The drones of `r` (released or switched on in this pass) changed.
    pub(in crate::swarm) fn mark(&mut self, r: &Row) {
        for &c in &r.col[..r.len as usize] {
            self.changed[c as usize / 4] = true;
        }
        self.any_changed |= r.len > 0;
    }

    /// Re-solves eq. 12 on the drones coupled to a changed one, writing their `ẋ` and their
    /// rows' `λ` (the rest are the last solve's); `false` when it declines (module docs) and
    /// the caller must solve in full. Clears the marks.
    pub(in crate::swarm) fn solve(
        &mut self,
        settings: KktSettings,
        m_diag: &[f64],
        f_nc: &[f64],
        rows: &[Row],
        xdot: &mut [f64],
        lambda: &mut [f64],
    ) -> bool {
        let n = self.changed.len();
        let any = std::mem::take(&mut self.any_changed);
        if !self.allowed || !any || m_diag.len() != 4 * n || lambda.len() != rows.len() {
            self.changed.fill(false);
            self.last_partial = false;
            return false;
        }
        let coupled = self.coupled_drones(rows);
        self.changed.fill(false);
        if 2 * coupled > n {
            self.last_partial = false;
            return false;
        }
        self.gather(m_diag, f_nc, rows, xdot);
        if self.solver.settings() != settings {
            self.solver.set_settings(settings);
        }
        let stats = self.solver.solve(
            &self.m,
            &self.f,
            &self.rows,
            &mut self.xdot,
            &mut self.lambda,
        );
        // A CG component (or an error, reported by the full solve with the full row indices)
        // leaves the tick to full solves.
        if !stats.is_ok_and(|s| s.cg_components == 0) {
            self.allowed = false;
            self.last_partial = false;
            return false;
        }
        self.scatter(xdot, lambda);
        self.last_partial = true;
        true
    }

    /// Marks the drones of the components holding a changed drone in `local` (compact indices
    /// in drone order, into `drones`); returns their count.
    fn coupled_drones(&mut self, rows: &[Row]) -> usize {
        let n = self.changed.len();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        for r in rows {
            let len = r.len as usize;
            if len < 2 {
                continue;
            }
            let mut a = find(&mut self.parent, r.col[0] / 4);
            for &c in &r.col[1..len] {
                let b = find(&mut self.parent, c / 4);
                if a != b {
                    let (lo, hi) = (a.min(b), a.max(b));
                    self.parent[hi as usize] = lo;
                    a = lo;
                }
            }
        }
        self.hot.clear();
        self.hot.resize(n, false);
        for d in 0..n {
            // parent[d] ≤ d: one forward pass leaves every drone pointing at its root.
            let root = self.parent[self.parent[d] as usize];
            self.parent[d] = root;
            self.hot[root as usize] |= self.changed[d];
        }
        self.local.clear();
        self.local.resize(n, NONE);
        self.drones.clear();
        for d in 0..n {
            if self.hot[self.parent[d] as usize] {
                self.local[d] = self.drones.len() as u32;
                self.drones.push(d as u32);
            }
        }
        self.drones.len()
    }

    /// The sub-system of the coupled drones: masses, `f_nc`, the last `ẋ` (CG's warm start) and
    /// their rows in row order, with columns renumbered.
    fn gather(&mut self, m_diag: &[f64], f_nc: &[f64], rows: &[Row], xdot: &[f64]) {
        let (m, f, x) = (&mut self.m, &mut self.f, &mut self.xdot);
        m.clear();
        f.clear();
        x.clear();
        for &d in &self.drones {
            let cols = 4 * d as usize..4 * d as usize + 4;
            m.extend_from_slice(&m_diag[cols.clone()]);
            f.extend_from_slice(&f_nc[cols.clone()]);
            x.extend_from_slice(&xdot[cols]);
        }
        self.rows.clear();
        self.row_of.clear();
        for (k, r) in rows.iter().enumerate() {
            // A row of no column touches no drone (and no component).
            let Some(&c0) = r.col[..r.len as usize].first() else {
                continue;
            };
            if self.local[c0 as usize / 4] == NONE {
                continue;
            }
            let mut sub = *r;
            for c in &mut sub.col[..r.len as usize] {
                *c = 4 * self.local[*c as usize / 4] + *c % 4;
            }
            self.rows.push(sub);
            self.row_of.push(k as u32);
        }
        self.lambda.clear();
        self.lambda.resize(self.rows.len(), 0.0);
    }

    /// Writes the sub-system's `ẋ` and `λ` back into the full system's.
    fn scatter(&self, xdot: &mut [f64], lambda: &mut [f64]) {
        for (k, &d) in self.drones.iter().enumerate() {
            let d = 4 * d as usize;
            xdot[d..d + 4].copy_from_slice(&self.xdot[4 * k..4 * k + 4]);
        }
        for (&k, &l) in self.row_of.iter().zip(&self.lambda) {
            lambda[k as usize] = l;
        }
    }
}

/// The root of `x`, halving the path on the way.
fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let g = parent[parent[x as usize] as usize];
        parent[x as usize] = g;
        x = g;
    }
    x
}
