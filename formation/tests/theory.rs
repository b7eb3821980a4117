//! The theory of every law over a sweep of swarm sizes, leaders and trees, against the paper's
//! claims and against dense linear algebra on `Q` itself.

use std::f64::consts::PI;

use formation::analysis::{DenseSpectrum, incidence_matrix, q_matrix, spectrum, steady_state};
use formation::spec::random_positions;
use formation::tree::InteractionTree;
use formation::{Formation, Law, Orientation, Polygon, SymmetryMeter, Vector2};
use nalgebra::{DMatrix, DVector};

const SIZES: &[usize] = &[3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 32, 64, 128];

fn removed_edges(n: usize) -> Vec<(usize, usize)> {
    vec![(n, 1), (1, 2), (n / 2, n / 2 + 1)]
}

fn build(
    n: usize,
    law: Law,
    leader: usize,
    removed: (usize, usize),
    orientation: Orientation,
) -> Formation {
    let tree = InteractionTree::without_edge(n, removed.0, removed.1).unwrap();
    let polygon = Polygon {
        n,
        phi0: 0.4,
        orientation,
    };
    Formation::new(polygon, law, leader, tree)
}

fn flat(p: &[Vector2<f64>]) -> DVector<f64> {
    DVector::from_iterator(2 * p.len(), p.iter().flat_map(|v| [v.x, v.y]))
}

/// `u = -Q p` computed by the agents' local laws, one agent at a time.
fn local_velocity(f: &Formation, p: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    f.agent_laws()
        .iter()
        .map(|law| {
            let nbrs: Vec<_> = law.neighbors().iter().map(|&j| p[j]).collect();
            law.command(0.0, p[law.id()], &nbrs)
        })
        .collect()
}

fn expected_null_dim(law: Law) -> usize {
    if law.is_anchored() { 1 } else { 2 }
}

/// The dense checks: Q = E E^T (+ anchor), PSD, same spectrum, local laws = -Q p, and the closed form is
/// the orthogonal projection of p0 onto the null space.
fn dense_checks(f: &Formation, p0: &[Vector2<f64>]) {
    let n = f.n();
    let q = q_matrix(f);
    let e = incidence_matrix(f);
    let mut eet = &e * e.transpose();
    if let Some(a) = f.anchor() {
        let mut blk = eet.fixed_view_mut::<2, 2>(2 * f.leader(), 2 * f.leader());
        blk += a;
    }
    assert!((&q - &eet).amax() < 1e-12, "Q != E E^T (+anchor)");
    assert!((&q - q.transpose()).amax() < 1e-14, "Q not symmetric");

    let eig = q.clone().symmetric_eigen();
    let min = eig.eigenvalues.min();
    assert!(min > -1e-10, "Q not PSD: min eigenvalue {min}");
    let (dense, _) = DenseSpectrum::of(&q);
    let fast = spectrum(f);
    assert_eq!(dense.null_dim, fast.null_dim);
    assert!(
        (dense.lambda_min - fast.lambda_min).abs() < 1e-9 * fast.lambda_max,
        "{dense:?} vs {fast:?}"
    );
    assert!(
        (dense.lambda_max - fast.lambda_max).abs() < 1e-9 * fast.lambda_max,
        "{dense:?} vs {fast:?}"
    );

    // Local laws are the rows of -Q.
    let u_local = flat(&local_velocity(f, p0));
    let u_q = -(&q * flat(p0));
    assert!(
        (&u_local - &u_q).amax() < 1e-12 * (1.0 + u_q.amax()),
        "local law != -Q p"
    );

    // The closed form is the orthogonal projection onto the null space of Q.
    let (p_inf, _) = steady_state(f, p0).unwrap();
    let tol = 1e-9 * fast.lambda_max.max(1.0);
    let null_basis: Vec<DVector<f64>> = (0..2 * n)
        .filter(|&k| eig.eigenvalues[k].abs() <= tol)
        .map(|k| eig.eigenvectors.column(k).into_owned())
        .collect();
    assert_eq!(null_basis.len(), expected_null_dim(f.law()));
    let x0 = flat(p0);
    let projection = null_basis
        .iter()
        .fold(DVector::zeros(2 * n), |acc, v| acc + v * v.dot(&x0));
    let scale = 1.0 + x0.amax();
    assert!(
        (projection - flat(&p_inf)).amax() < 1e-9 * scale,
        "closed form is not the projection"
    );
}

#[test]
fn spectra_null_spaces_and_closed_forms_over_the_sweep() {
    for &n in SIZES {
        let p0 = random_positions(n, n as u64, 3.0);
        for orientation in [Orientation::Ccw, Orientation::Cw] {
            for removed in removed_edges(n) {
                for law in [Law::Rotational, Law::FreeReflection, Law::Augmented] {
                    let leaders: Vec<usize> = if law.is_anchored() {
                        (0..n).collect()
                    } else {
                        vec![0]
                    };
                    for leader in leaders {
                        let f = build(n, law, leader, removed, orientation);
                        let what = format!(
                            "n={n} {law} leader={} removed={removed:?} {orientation:?}",
                            leader + 1
                        );
                        let s = spectrum(&f);
                        assert_eq!(s.null_dim, expected_null_dim(law), "{what}: null_dim");

                        // The paper's rates with the leader at an end of the path.
                        let end_leader = f.tree().degree(leader) == 1;
                        if !law.is_anchored() {
                            let expected = 2.0 - 2.0 * (PI / n as f64).cos();
                            assert!(
                                (s.lambda_min - expected).abs() < 1e-12,
                                "{what}: lambda_min {}",
                                s.lambda_min
                            );
                        } else if end_leader {
                            let expected = 2.0 - 2.0 * (PI / (2.0 * n as f64)).cos();
                            assert!(
                                (s.lambda_min - expected).abs() < 1e-12,
                                "{what}: lambda_min {}",
                                s.lambda_min
                            );
                        }
                        assert!(
                            s.lambda_max <= 4.0 + 1.0,
                            "{what}: lambda_max {}",
                            s.lambda_max
                        );

                        let dense = n <= 12 || leader == 0 || leader == n / 2;
                        if dense {
                            dense_checks(&f, &p0);
                        }

                        // Local laws vanish at the closed-form limit.
                        let (p_inf, _) = steady_state(&f, &p0).unwrap();
                        let u = local_velocity(&f, &p_inf);
                        let umax = u.iter().map(|v| v.norm()).fold(0.0, f64::max);
                        assert!(umax < 1e-12 * 10.0, "{what}: u at the limit = {umax}");
                        if law.is_anchored() {
                            let size = p_inf.iter().map(|p| p.norm()).fold(0.0, f64::max);
                            let cnv = SymmetryMeter::new(&f).measure(&p_inf).cnv_full;
                            assert!(
                                cnv < 1e-12 * size.max(1e-300),
                                "{what}: cnv_full of the limit = {cnv}"
                            );
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn forward_euler_converges_to_the_closed_form() {
    for n in 3..=12 {
        let p0 = random_positions(n, 100 + n as u64, 4.0);
        for removed in removed_edges(n) {
            for law in [Law::Rotational, Law::FreeReflection, Law::Augmented] {
                let leaders: Vec<usize> = if law.is_anchored() {
                    (0..n).collect()
                } else {
                    vec![0]
                };
                for leader in leaders {
                    let f = build(n, law, leader, removed, Orientation::Cw);
                    let s = spectrum(&f);
                    let dt = 0.9 * s.dt_max();
                    // The slowest mode's Euler factor is (1 - dt lambda_min); the fastest's |1 - dt lambda_max| = 0.8.
                    let rate = (1.0 - dt * s.lambda_min).abs().max(0.8);
                    let steps = (1e-12f64.ln() / rate.ln()).ceil() as u64;
                    let p = f.euler(&p0, dt, steps);
                    let (p_inf, _) = steady_state(&f, &p0).unwrap();
                    let err = p
                        .iter()
                        .zip(&p_inf)
                        .map(|(a, b)| (a - b).norm())
                        .fold(0.0, f64::max);
                    assert!(
                        err < 1e-9 * 4.0,
                        "n={n} {law} leader={} {removed:?}: |p - p_inf| = {err}",
                        leader + 1
                    );
                }
            }
        }
    }
}

#[test]
fn euler_with_holds_is_euler_with_zero_commands_on_the_held_steps() {
    let f = build(6, Law::Augmented, 2, (6, 1), Orientation::Ccw);
    let p0 = random_positions(6, 11, 3.0);
    let dt = 0.05;
    let bits = |p: &[Vector2<f64>]| -> Vec<[u64; 2]> {
        p.iter().map(|v| [v.x.to_bits(), v.y.to_bits()]).collect()
    };
    // Nobody held: the plain scheme, bit for bit.
    assert_eq!(
        bits(&f.euler_with(&p0, dt, 300, |_, _| false)),
        bits(&f.euler(&p0, dt, 300))
    );
    // Agent 4 held from step 100 on: it stops where the plain scheme had it at step 100, and
    // the others go on without it (they end elsewhere than in the plain run).
    let at_100 = f.euler(&p0, dt, 100);
    let held = f.euler_with(&p0, dt, 300, |k, i| i == 3 && k >= 100);
    let plain = f.euler(&p0, dt, 300);
    assert_eq!(held[3], at_100[3]);
    assert_ne!(held[3], plain[3]);
    for i in [0, 1, 2, 4, 5] {
        assert_ne!(held[i], plain[i], "agent {} feels the held one", i + 1);
    }
    // Everyone held on every step: nobody moves.
    assert_eq!(f.euler_with(&p0, dt, 50, |_, _| true), p0);
    // The question is asked once per step and agent, in step order.
    let mut asked = Vec::new();
    f.euler_with(&p0, dt, 3, |k, i| {
        asked.push((k, i));
        false
    });
    let expected: Vec<(u64, usize)> = (0..3).flat_map(|k| (0..6).map(move |i| (k, i))).collect();
    assert_eq!(asked, expected);
}

#[test]
fn odd_n_reflections_fix_a_vertex_and_still_reach_cnv() {
    for n in [3, 5, 7, 9, 11] {
        let f = build(n, Law::Augmented, 0, (n, 1), Orientation::Ccw);
        // Every reflection of C_nv fixes some label when n is odd: no "free" reflection exists,
        // yet the law built on the swapping reflections converges to a C_nv formation.
        for e in f.tree().edges() {
            let g = formation::group::DihedralElement::reflection_swapping(e.i, e.j, n);
            assert!(
                (0..n).any(|i| g.act(i, n) == i),
                "n={n}: swapping reflection fixes no vertex"
            );
        }
        let p0 = random_positions(n, 7, 2.0);
        let s = spectrum(&f);
        let dt = 0.5 * s.dt_max();
        let steps = (1e-13f64.ln() / (1.0 - dt * s.lambda_min).ln()).ceil() as u64;
        let p = f.euler(&p0, dt, steps);
        let sym = SymmetryMeter::new(&f).measure(&p);
        let initial = SymmetryMeter::new(&f).measure(&p0);
        assert!(
            sym.cnv_full < 1e-9 * initial.cnv_full,
            "n={n}: cnv_full {} from {}",
            sym.cnv_full,
            initial.cnv_full
        );
    }
}

#[test]
fn maneuver_theory_is_that_of_the_augmented_law() {
    let aug = build(8, Law::Augmented, 2, (8, 1), Orientation::Ccw);
    let man = build(8, Law::Maneuver, 2, (8, 1), Orientation::Ccw);
    assert_eq!(q_matrix(&aug), q_matrix(&man));
    let _: DMatrix<f64> = incidence_matrix(&man);
}
