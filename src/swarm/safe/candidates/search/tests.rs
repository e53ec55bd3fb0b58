//! The per-drone reach search against the all-pairs loop and the filter it feeds.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};

use super::super::tests::{sidestep_settings, swarm, variants};
use super::super::{pack, Packed, PairFilter};
use super::RadiusSearch;
use crate::ggplc::Baumgarte;
use crate::model::Kinematics;
use crate::swarm::neighbors::Grid;

/// A show layer with a few fast drones (the swarm-wide reach is set by those).
fn fast_few(n: usize, rng: &mut impl Rng) -> Vec<Kinematics> {
    let mut d = swarm(n, rng);
    for k in d.iter_mut().step_by(40) {
        k.v = Vector3::from([0, 1, 2].map(|_| rng.gen_range(-6.0..6.0)));
    }
    d
}

/// Every pair the filter keeps (as candidate or for the sidestep) is reported, once, in the
/// all-pairs loop's order, and nothing outside the radii is; the search hands the filter far
/// fewer pairs than the swarm-wide reach.
#[test]
fn reports_every_pair_the_filter_keeps_in_order() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let side = sidestep_settings();
    let mut search = RadiusSearch::default();
    let mut grid = Grid::new();
    // (drones, a few fast ones, the variant of the settings)
    let cases = [
        (400usize, false, 1),
        (1000, true, 0),
        (2500, true, 0),
        (1000, false, 2),
    ];
    let variants = variants();
    for (c, (n, fast, v)) in cases.into_iter().enumerate() {
        let col = &variants[v];
        let drones = if fast {
            fast_few(n, &mut rng)
        } else {
            swarm(n, &mut rng)
        };
        let mut pk = vec![];
        pack(&drones, &mut pk);
        let f = PairFilter::new(col, Some(&side));
        let p: Vec<Vector3<f64>> = drones.iter().map(|d| d.p).collect();
        let reach = super::super::super::sphere_reach(&drones, col, Some(&side));
        let mut got = vec![];
        // (Whether it pays is not this test's question.)
        assert!(search.pairs(&f, &pk, f64::INFINITY, &mut got), "case {c}");
        let found = got.clone();
        search.sort(n, &mut got);
        assert!(
            got.windows(2).all(|w| w[0] < w[1]),
            "case {c}: not sorted, or twice"
        );
        let mut by_std = found.clone();
        by_std.sort_unstable();
        assert_eq!(got, by_std, "case {c}");
        let mut want = 0;
        for i in 0..n {
            for j in i + 1..n {
                let (p, q) = (&pk[i], &pk[j]);
                if f.maybe_candidate(p, q) || f.maybe_sidestep(p, q) {
                    want += 1;
                    let pair = (i as u32, j as u32);
                    assert!(
                        got.binary_search(&pair).is_ok(),
                        "case {c}: missed {pair:?}"
                    );
                }
            }
        }
        for &(i, j) in &got {
            let (i, j) = (i as usize, j as usize);
            let d = (drones[i].p - drones[j].p).norm();
            assert!(i < j && d < search.rho[i] + search.rho[j], "case {c}");
        }
        let mut wide = vec![];
        grid.pairs_within(&p, reach, &mut wide);
        let what = format!(
            "case {c}: {want} kept, {} found, {} by the grid",
            got.len(),
            wide.len()
        );
        assert!(want > 0 && got.len() >= want, "{what}");
        if fast {
            assert!(got.len() * 3 < wide.len(), "{what}");
            assert!(search.pairs(&f, &pk, reach.x, &mut got), "{what}: worth it");
        }
    }
}

/// It declines where it cannot help or pay: the filter off, entries not finite, a swarm-wide
/// reach about the median drone's, a crowded grid.
#[test]
fn declines_without_a_bound_a_finite_swarm_or_room() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(22);
    let col = variants().remove(0);
    let drones = swarm(600, &mut rng);
    let mut pk: Vec<Packed> = vec![];
    pack(&drones, &mut pk);
    let mut search = RadiusSearch::default();
    let mut out = vec![];
    let f = PairFilter::new(&col, None);
    assert!(search.pairs(&f, &pk, f64::INFINITY, &mut out));
    // Not worth it: a swarm-wide reach barely above the median drone's.
    let median = 2.0 * search.median_radius();
    assert!(!search.pairs(&f, &pk, median * super::WORTH, &mut out));
    assert!(search.pairs(&f, &pk, median * super::WORTH * 1.01, &mut out));
    let mut off = col.clone();
    off.gains = Baumgarte::from_beta([100.0, 5.0, -50.0, 2.0]);
    assert!(!search.pairs(&PairFilter::new(&off, None), &pk, f64::INFINITY, &mut out));
    for bad in [f64::NAN, f64::INFINITY] {
        for x in 0..4 {
            let mut b = pk.clone();
            b[17][x][1] = bad;
            assert!(
                !search.pairs(&f, &b, f64::INFINITY, &mut out),
                "{bad} in entry {x}"
            );
        }
    }
    // A cluster at one point and a straggler 10⁶ m away: the cells would hold everyone.
    let mut crowd: Vec<Packed> = vec![[[0.0; 3]; 4]; 600];
    crowd[599][0] = [1e6, 1e6, 0.0];
    assert!(!search.pairs(&f, &crowd, f64::INFINITY, &mut out));
    assert!(
        search.pairs(&f, &pk, f64::INFINITY, &mut out),
        "usable again"
    );
}

/// The pair list gives, tick after tick, exactly the pairs a fresh scan finds, while the drones
/// move and their radii change; it scans again only now and then.
#[test]
fn the_pair_list_gives_a_fresh_scan_s_pairs_every_tick() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(24);
    let col = variants().remove(0);
    let f = PairFilter::new(&col, Some(&sidestep_settings()));
    let mut drones = fast_few(1000, &mut rng);
    let mut kept = RadiusSearch::default();
    let (mut got, mut want, mut pk) = (vec![], vec![], vec![]);
    let ticks = 200;
    for tick in 0..ticks {
        let dt = 0.005;
        for d in drones.iter_mut() {
            d.p += d.v * dt;
            // Radii grow and shrink with the deviations of v, a and j.
            d.v += Vector3::from([0, 1, 2].map(|_| rng.gen_range(-0.01..0.01)));
            d.a += Vector3::from([0, 1, 2].map(|_| rng.gen_range(-0.05..0.05)));
        }
        pack(&drones, &mut pk);
        assert!(kept.pairs(&f, &pk, f64::INFINITY, &mut got), "tick {tick}");
        let mut fresh = RadiusSearch::default();
        assert!(
            fresh.pairs(&f, &pk, f64::INFINITY, &mut want),
            "tick {tick}"
        );
        got.sort_unstable();
        want.sort_unstable();
        assert!(!want.is_empty() && got == want, "tick {tick}");
    }
    assert!(
        kept.scans > 1 && kept.scans * 4 < ticks,
        "{} scans in {ticks} ticks",
        kept.scans
    );
}
