//! Where each component's stored factor starts in an LDLᵀ's step and entry arrays: the index
//! shared by the bitmask LDLᵀ (module `small`) and the list LDLᵀ (module `list`).

use super::NONE;

/// Per component the first step and the first entry of its stored factor, `(NONE, NONE)` while
/// it has none.
#[derive(Clone, Debug, Default)]
pub(super) struct FactorIndex(Vec<(u32, u32)>);

impl FactorIndex {
    /// Forgets every stored factor; room for `ncomp` components.
    pub(super) fn reset(&mut self, ncomp: usize) {
        self.0.clear();
        self.0.resize(ncomp, (NONE, NONE));
    }

    /// Whether component `comp` has a stored factor.
    pub(super) fn has(&self, comp: usize) -> bool {
        self.0[comp].0 != NONE
    }

    /// Component `comp`'s first step and first entry.
    pub(super) fn get(&self, comp: usize) -> (u32, u32) {
        self.0[comp]
    }

    /// Records that component `comp`'s factor starts at `step` and `entry`.
    pub(super) fn set(&mut self, comp: usize, step: usize, entry: usize) {
        self.0[comp] = (step as u32, entry as u32);
    }

    /// Room for how many components (the `ncomp` of the last [`FactorIndex::reset`]).
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.0.len()
    }
}
