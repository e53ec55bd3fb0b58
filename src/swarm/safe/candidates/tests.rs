//! The pre-filter against the exact tests it stands in for.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};

use super::*;
use crate::ggplc::Baumgarte;
use crate::swarm::collision::{CollisionModel, DEFAULT_MAX_SNAP};
use crate::swarm::neighbors::{self, Grid};
use crate::swarm::sidestep;

fn settings(gains: Baumgarte, d_act: f64, braking_time: Option<f64>) -> CollisionSettings {
    CollisionSettings {
        model: CollisionModel::Sphere,
        d_safe: 1.5,
        d_act,
        braking_time,
        priority: 1e3,
        gains,
        max_snap: DEFAULT_MAX_SNAP,
        contact_hysteresis: 5.0,
        release_pulling: true,
        max_solves: 16,
        sidestep: None,
    }
}

/// The variants: barrier reach with two gain sets (one with `β1² < 2β0β2`, where the reach
/// falls back to `d_safe + (β1/β0) v`), a large `d_act`, and two braking times.
pub(in crate::swarm::safe) fn variants() -> Vec<CollisionSettings> {
    let show = Baumgarte::from_pairs([3.0, 3.5], [1.0, 1.0]);
    let paper = Baumgarte::from_beta([97.409, 117.49, 55.057, 11.904]);
    let no_root = Baumgarte::from_beta([100.0, 5.0, 50.0, 2.0]);
    vec![
        settings(show, 2.25, None),
        settings(paper, 2.25, None),
        settings(no_root, 2.25, None),
        settings(show, 9.0, None),
        settings(show, 2.25, Some(1.0)),
        settings(show, 2.25, Some(0.0)),
    ]
}

/// The show's keep-right sidestep (reach 4.5 m).
pub(in crate::swarm::safe) fn sidestep_settings() -> SidestepSettings {
    SidestepSettings {
        rho: 0.75,
        side: 1.0,
        tie: Vector3::x(),
        reach: 4.5,
        d_safe: 1.5,
    }
}

fn vec3(rng: &mut impl Rng, scale: f64) -> [f64; 3] {
    [0, 1, 2].map(|_| rng.gen_range(-scale..scale))
}

fn packed(p: [f64; 3], rng: &mut impl Rng, scale: [f64; 3]) -> Packed {
    [
        p,
        vec3(rng, scale[0]),
        vec3(rng, scale[1]),
        vec3(rng, scale[2]),
    ]
}

fn rel(p: &Packed, q: &Packed) -> [Vector3<f64>; 4] {
    [0, 1, 2, 3].map(|x| Vector3::from(p[x]) - Vector3::from(q[x]))
}

/// The filter never drops a pair the exact test accepts: random kinematics, random distances,
/// pairs placed at the exact candidate distance (±4 ulps), and non-finite entries.
#[test]
fn never_rejects_a_candidate() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
    for (v, col) in variants().iter().enumerate() {
        let f = PairFilter::new(col, None);
        assert!(f.on, "variant {v}");
        // Counted over the random distances (at the boundary the filter keeps both sides).
        let (mut exact_in, mut kept, mut total) = (0usize, 0usize, 0usize);
        for k in 0..200_000 {
            let scale = [6.0, 8.0, 40.0];
            let mut p = packed(vec3(&mut rng, 1.0), &mut rng, scale);
            let q = packed([0.0; 3], &mut rng, scale);
            if k % 2 == 0 {
                // At the boundary: the candidate distance depends on the direction only.
                let u = Vector3::from(p[0]).normalize();
                let mut d = rel(&p, &q);
                d[0] = u;
                let dist = col.candidate_distance(&d);
                let t = 1.0 + rng.gen_range(-4i32..=4) as f64 * f64::EPSILON;
                p[0] = (u * dist * t).into();
            } else {
                let s = rng.gen_range(0.0..40.0);
                p[0] = p[0].map(|x| x * s);
            }
            if k % 1000 == 1 {
                let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][k % 3];
                p[rng.gen_range(0..4)][rng.gen_range(0..3)] = bad;
            }
            let exact = col.candidate(&rel(&p, &q)).is_some();
            let fast = f.maybe_candidate(&p, &q);
            assert!(fast || !exact, "variant {v}, case {k}: {p:?} {q:?}");
            if k % 2 == 1 {
                exact_in += exact as usize;
                kept += fast as usize;
                total += 1;
            }
        }
        // Not a pass-all filter: it drops most of the pairs the exact test drops.
        let dropped_exact = total - exact_in;
        let dropped = total - kept;
        assert!(exact_in > 5_000, "variant {v}: {exact_in}");
        assert!(
            dropped * 10 > dropped_exact * 8,
            "variant {v}: drops {dropped} of {dropped_exact}"
        );
    }
}

/// Gains the bound does not cover (a negative β2) switch the filter off.
#[test]
fn uncovered_gains_keep_every_pair() {
    let col = settings(Baumgarte::from_beta([100.0, 5.0, -50.0, 2.0]), 2.25, None);
    let f = PairFilter::new(&col, None);
    let far = [[1e3, 0.0, 0.0], [0.0; 3], [0.0; 3], [0.0; 3]];
    assert!(f.maybe_candidate(&far, &[[0.0; 3]; 4]));
}

/// `pair_shift` is an exact zero (all bits) for every pair the sidestep test drops.
#[test]
fn sidestep_drops_only_zero_shifts() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(19);
    let side = sidestep_settings();
    let col = settings(Baumgarte::from_pairs([3.0, 3.5], [1.0, 1.0]), 2.25, None);
    let f = PairFilter::new(&col, Some(&side));
    let (mut dropped, mut nonzero) = (0, 0);
    for k in 0..100_000 {
        let u = Vector3::from(vec3(&mut rng, 1.0));
        let dist = if k % 2 == 0 {
            side.reach * (1.0 + rng.gen_range(-4i32..=4) as f64 * f64::EPSILON)
        } else {
            rng.gen_range(0.0..10.0)
        };
        let pj = Vector3::from(vec3(&mut rng, 50.0));
        let pi = pj + u.normalize() * dist;
        // Goals beyond each other (the shift is non-zero wherever the distance allows).
        let gi = pi + (pj - pi) * 10.0;
        let gj = pj + (pi - pj) * 10.0;
        let sh = sidestep::pair_shift(&side, &pi, &pj, &gi, &gj);
        let (p, q): (Packed, Packed) = ([pi.into(), [0.0; 3], [0.0; 3], [0.0; 3]], {
            let mut q = [[0.0; 3]; 4];
            q[0] = pj.into();
            q
        });
        if !f.maybe_sidestep(&p, &q) {
            dropped += 1;
            assert!(
                sh.iter().all(|x| x.to_bits() == 0),
                "case {k}: {sh:?} at {dist}"
            );
        }
        nonzero += (sh != Vector3::zeros()) as usize;
    }
    assert!(dropped > 20_000 && nonzero > 20_000, "{dropped} {nonzero}");
    assert!(!PairFilter::new(&col, None).maybe_sidestep(&[[0.0; 3]; 4], &[[0.0; 3]; 4]));
}

/// A swarm in a show transition: positions in a layer, velocities up to 3 m/s in all directions.
pub(in crate::swarm::safe) fn swarm(n: usize, rng: &mut impl Rng) -> Vec<Kinematics> {
    let edge = 3.0 * (n as f64).sqrt();
    (0..n)
        .map(|_| {
            let z = Vector3::zeros();
            Kinematics {
                p: Vector3::new(
                    rng.gen_range(0.0..edge),
                    rng.gen_range(0.0..edge),
                    rng.gen_range(0.0..3.0),
                ),
                v: Vector3::from(vec3(rng, 1.7)),
                a: Vector3::from(vec3(rng, 0.5)),
                j: Vector3::from(vec3(rng, 1.0)),
                axes: [Vector3::x(), Vector3::y(), Vector3::z()],
                w: z,
                ft: 9.8,
                ftd: 0.0,
            }
        })
        .collect()
}

/// The grid's (or the all-pairs loop's) pairs after the filter, under the exact test, are the
/// unfiltered pairs under the exact test, in the same order; and the sidestep's pairs hold every
/// pair within its reach, in the same order.
#[test]
fn filtered_grid_output_is_the_exact_subsequence() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
    let side = sidestep_settings();
    let mut grid = Grid::new();
    for (n, col) in [200usize, 1000, 3000].into_iter().zip(variants()) {
        let drones = swarm(n, &mut rng);
        let p: Vec<Vector3<f64>> = drones.iter().map(|d| d.p).collect();
        let reach = super::super::sphere_reach(&drones, &col, Some(&side));
        let mut all = vec![];
        if n <= super::super::BRUTE_FORCE_MAX {
            neighbors::all_pairs(&p, reach, &mut all);
        } else {
            grid.pairs_within(&p, reach, &mut all);
        }
        let mut pk = vec![];
        pack(&drones, &mut pk);
        let (mut kept, mut near) = (all.clone(), vec![]);
        PairFilter::new(&col, Some(&side)).split(&pk, &mut kept, &mut near);
        let is_candidate = |&&(i, j): &&(u32, u32)| {
            let d = collision::relative(&drones[i as usize], &drones[j as usize]);
            col.candidate(&d).is_some()
        };
        assert!(
            subsequence(&kept, &all) && subsequence(&near, &all),
            "n = {n}"
        );
        let want: Vec<_> = all.iter().filter(is_candidate).collect();
        let got: Vec<_> = kept.iter().filter(is_candidate).collect();
        assert_eq!(got, want, "n = {n}");
        let within = |&&(i, j): &&(u32, u32)| {
            (drones[i as usize].p - drones[j as usize].p).norm() < side.reach
        };
        let want: Vec<_> = all.iter().filter(within).collect();
        let got: Vec<_> = near.iter().filter(within).collect();
        assert_eq!(got, want, "n = {n}: sidestep pairs");
        // The filter does work: most of the grid's pairs are gone.
        let what = format!(
            "n = {n}: {} of {} kept, {} near",
            kept.len(),
            all.len(),
            near.len()
        );
        assert!(!want.is_empty() && kept.len() * 2 < all.len(), "{what}");
        assert!(near.len() < all.len(), "{what}");
    }
}

/// Whether `a` is a subsequence of `b` (same order).
fn subsequence(a: &[(u32, u32)], b: &[(u32, u32)]) -> bool {
    let mut it = b.iter();
    a.iter().all(|x| it.any(|y| y == x))
}
