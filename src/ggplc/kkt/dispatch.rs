//! The dispatch: which method solves a component of two or more columns, from its size, its
//! shape and its rows' priorities. A pure function of the settings and the component.

use super::{KktSettings, LargeMethod};

/// The exact factorization of a component.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Factor {
    /// Complete drone triples of at most [`KktSettings::block_dense_max`] drones: the
    /// bitmask block LDLᵀ over nodes.
    Block,
    /// Larger triple components: the block LDLᵀ on node adjacency lists.
    BlockList,
    /// At most [`KktSettings::dense_max`] columns: the bitmask LDLᵀ.
    Small,
    /// The rest: the list LDLᵀ.
    List,
}

/// How one component is solved: by CG when `cg` (falling back to `factor` when CG stalls and
/// the large method is [`LargeMethod::Direct`]), else by `factor`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Plan {
    pub(super) cg: bool,
    pub(super) factor: Factor,
}

/// The plan for a component of `nc ≥ 2` columns. `triples` tells whether its columns are
/// complete drone triples (`4i, 4i+1, 4i+2` for every drone touched: safe mode, whose
/// separation rows span the x, y, z of two drones), `alpha_range` the least and largest α of
/// its rows; each is asked only when the answer matters.
pub(super) fn plan(
    s: &KktSettings,
    nc: usize,
    triples: impl FnOnce() -> bool,
    alpha_range: impl FnOnce() -> (f64, f64),
) -> Plan {
    // Complete drone triples: block LDLᵀ over nodes, ahead of the scalar paths. Up to
    // `block_dense_max` drones the bitmask block LDLᵀ, above it the list block LDLᵀ (unless
    // CG takes the component below).
    let triples = nc > s.block_min && nc >= 2 * 3 && triples();
    let block = triples && nc <= 3 * s.block_dense_max;
    let small = !triples && nc <= s.dense_max;
    let mut cg = !block && !small && (s.large_method == LargeMethod::Cg || nc > s.direct_max);
    if cg && s.large_method == LargeMethod::Direct {
        // Rows of several priorities (safe mode: α spans 10⁶) leave H too ill-conditioned
        // for Jacobi-CG: those components take the exact list LDLᵀ whatever their size.
        let (lo, hi) = alpha_range();
        cg = hi <= s.cg_alpha_spread * lo;
    }
    let factor = match (triples, block, small) {
        (true, true, _) => Factor::Block,
        (true, false, _) => Factor::BlockList,
        (false, _, true) => Factor::Small,
        (false, _, false) => Factor::List,
    };
    Plan { cg, factor }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan_of(s: &KktSettings, nc: usize, triples: bool, spread: f64) -> Plan {
        plan(s, nc, || triples, || (1.0, spread))
    }

    #[test]
    fn each_shape_takes_its_method() {
        let s = KktSettings::default();
        let direct = |factor| Plan { cg: false, factor };
        assert_eq!(plan_of(&s, 2, false, 1.0), direct(Factor::Small));
        assert_eq!(plan_of(&s, 128, false, 1.0), direct(Factor::Small));
        assert_eq!(plan_of(&s, 129, false, 1.0), direct(Factor::List));
        assert_eq!(
            plan_of(&s, 6, true, 1.0),
            direct(Factor::Small),
            "not above block_min"
        );
        assert_eq!(plan_of(&s, 9, true, 1.0), direct(Factor::Block));
        assert_eq!(plan_of(&s, 384, true, 1.0), direct(Factor::Block));
        assert_eq!(plan_of(&s, 387, true, 1e6), direct(Factor::BlockList));
        let cg = |factor| Plan { cg: true, factor };
        assert_eq!(plan_of(&s, 257, false, 1.0), cg(Factor::List));
        assert_eq!(plan_of(&s, 387, true, 1.0), cg(Factor::BlockList));
        assert_eq!(
            plan_of(&s, 257, false, 11.0),
            direct(Factor::List),
            "mixed priorities"
        );
        let s = s.with_large_method(LargeMethod::Cg);
        assert_eq!(plan_of(&s, 129, false, 1e6), cg(Factor::List));
        assert_eq!(plan_of(&s, 9, true, 1.0), direct(Factor::Block));
    }
}
