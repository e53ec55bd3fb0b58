//! Config gains to Baumgarte coefficients. The conversion lives on the law's side of the config
//! boundary so that `ggplc` knows nothing of config files.

use crate::config::Gains;
use crate::ggplc::Baumgarte;

impl Baumgarte {
    /// From validated config gains (either form).
    pub fn from_gains(g: &Gains) -> Self {
        match g {
            Gains::Beta(b) => Self::from_beta(*b),
            Gains::Pairs { omega, zeta } => Self::from_pairs(*omega, *zeta),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_gains_both_forms() {
        let g = Gains::Pairs {
            omega: [2.0, 3.0],
            zeta: [1.0, 0.5],
        };
        assert_eq!(
            Baumgarte::from_gains(&g),
            Baumgarte::from_pairs([2.0, 3.0], [1.0, 0.5])
        );
        let g = Gains::Beta([1.0, 2.0, 3.0, 4.0]);
        assert_eq!(Baumgarte::from_gains(&g).beta, [1.0, 2.0, 3.0, 4.0]);
    }
}
