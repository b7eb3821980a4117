//! The maneuvering law: the reference in closed form, and convergence in the moving frame only
//! with the anchor that turns with the formation.

use formation::FormationSpec;
use formation::reference::Segment;
use formation::{ManeuverAnchor, Reference, SymmetryMeter, Vector2};

fn paper_trajectory() -> Reference {
    Reference {
        r0: [1.0, -0.5],
        v0: [0.5, 0.2],
        v1: [0.0, 0.3],
        theta0: 0.3,
        omega0: 0.1,
        omega1: 0.05,
        s0: 1.0,
        alpha0: 0.01,
        alpha1: 0.005,
        nu: 0.5,
        segments: vec![],
    }
}

/// Relative C_nv residual of the moving-frame coordinates after `steps` Euler steps.
fn zeta_residual(anchor: ManeuverAnchor, reference: Reference, dt: f64, t_end: f64) -> f64 {
    let s = FormationSpec {
        n: 4,
        law: formation::Law::Maneuver,
        maneuver_anchor: anchor,
        reference,
        dt,
        steps: (t_end / dt).round() as u64,
        ..FormationSpec::default()
    };
    let setup = s.build().unwrap();
    let f = &setup.formation;
    let p = f.euler(&setup.initial, s.dt, s.steps);
    let chi = f.reference().at(s.dt * s.steps as f64);
    let zeta: Vec<Vector2<f64>> = p.iter().map(|p| chi.formation_from_world(*p)).collect();
    let size = zeta.iter().map(|z| z.norm()).fold(0.0, f64::max);
    SymmetryMeter::new(f).measure(&zeta).cnv_full / size
}

#[test]
fn only_the_rotated_anchor_reaches_the_moving_cnv_formation() {
    let rotated = zeta_residual(ManeuverAnchor::Rotated, paper_trajectory(), 0.02, 120.0);
    let none = zeta_residual(ManeuverAnchor::None, paper_trajectory(), 0.02, 120.0);
    let fixed = zeta_residual(ManeuverAnchor::Fixed, paper_trajectory(), 0.02, 120.0);
    assert!(
        rotated < 1e-2,
        "rotated anchor: relative residual {rotated}"
    );
    assert!(none > 0.5, "no anchor: relative residual {none}");
    assert!(
        fixed > 0.5,
        "fixed anchor with omega != 0: relative residual {fixed}"
    );
    // What is left with the rotated anchor is forward Euler's O(dt) bias on the moving
    // reference, not the law: it shrinks with dt, while the others' residual does not.
    let finer = zeta_residual(ManeuverAnchor::Rotated, paper_trajectory(), 0.005, 120.0);
    assert!(
        finer < 0.4 * rotated,
        "rotated anchor: {finer} at dt/4 vs {rotated}"
    );
    let none_finer = zeta_residual(ManeuverAnchor::None, paper_trajectory(), 0.005, 120.0);
    assert!(none_finer > 0.5, "no anchor at dt/4: {none_finer}");
}

#[test]
fn scripted_segments_are_integrated_exactly() {
    let reference = Reference {
        r0: [1.0, 2.0],
        theta0: 0.5,
        s0: 2.0,
        segments: vec![
            Segment {
                duration: 2.0,
                v: [1.0, 0.0],
                omega: 0.25,
                alpha: 0.1,
            },
            Segment {
                duration: 3.0,
                v: [0.0, -2.0],
                omega: -0.5,
                alpha: 0.0,
            },
            Segment {
                duration: 1.5,
                v: [0.5, 0.5],
                omega: 0.0,
                alpha: -0.2,
            },
        ],
        ..Reference::default()
    };
    // Closed form, piece by piece.
    let at = |t: f64| -> (Vector2<f64>, f64, f64) {
        if t < 2.0 {
            (
                Vector2::new(1.0 + t, 2.0),
                0.5 + 0.25 * t,
                2.0 * (0.1 * t).exp(),
            )
        } else if t < 5.0 {
            let u = t - 2.0;
            (
                Vector2::new(3.0, 2.0 - 2.0 * u),
                1.0 - 0.5 * u,
                2.0 * 0.2f64.exp(),
            )
        } else if t < 6.5 {
            let u = t - 5.0;
            (
                Vector2::new(3.0 + 0.5 * u, -4.0 + 0.5 * u),
                -0.5,
                2.0 * (0.2 - 0.2 * u).exp(),
            )
        } else {
            (Vector2::new(3.75, -3.25), -0.5, 2.0 * (0.2f64 - 0.3).exp())
        }
    };
    for k in 0..=80 {
        let t = 0.1 * k as f64;
        let (r, theta, s) = at(t);
        let got = reference.at(t);
        assert!((got.r - r).norm() < 1e-12, "t={t}: r {:?} vs {r:?}", got.r);
        assert!((got.theta - theta).abs() < 1e-12, "t={t}: theta");
        assert!((got.s - s).abs() < 1e-12, "t={t}: s {} vs {s}", got.s);
    }
    // A formation following the script keeps converging in its moving frame.
    let scripted = Reference {
        segments: reference.segments.clone(),
        ..Reference::default()
    };
    assert!(zeta_residual(ManeuverAnchor::Rotated, scripted, 0.02, 80.0) < 1e-2);
}

/// The C4v maneuver scenario's formation (`scenarios/c4v-maneuver.toml`) with `feedforward`.
fn c4v_maneuver(feedforward: formation::ManeuverFeedforward, dt: f64) -> FormationSpec {
    FormationSpec {
        n: 4,
        law: formation::Law::Maneuver,
        leader: 1.into(),
        removed_edge: Some([4, 1]),
        phi0: 3.0 * std::f64::consts::FRAC_PI_4,
        orientation: formation::Orientation::Cw,
        dt,
        steps: (200.0 / dt).round() as u64,
        initial: Some(vec![
            [-2.861746, -1.873095],
            [0.787877, -1.048173],
            [1.051232, 1.614647],
            [-2.887063, 2.034128],
        ]),
        maneuver_anchor: ManeuverAnchor::Rotated,
        maneuver_feedforward: feedforward,
        reference: paper_trajectory(),
        ..FormationSpec::default()
    }
}

/// One secant step moves the moving-frame coordinates by exactly the static law's step,
/// `zeta_{k+1} = (I - dt Q) zeta_k`, to within a few ULPs of the positions' size.
#[test]
fn a_secant_step_is_the_static_step_in_the_moving_frame() {
    use formation::analysis::q_matrix;
    use nalgebra::DVector;
    for (dt, k) in [(0.02, 0), (0.02, 3217), (0.005, 15_999)] {
        let spec = c4v_maneuver(formation::ManeuverFeedforward::Secant, dt);
        let setup = spec.build().expect("a valid spec");
        let f = &setup.formation;
        let n = f.n();
        let t = k as f64 * dt;
        let chi = f.reference().at(t);
        // Positions around the moving formation, far from symmetric.
        let p: Vec<Vector2<f64>> = formation::spec::random_positions(n, 7 + k, 3.0)
            .iter()
            .map(|q| chi.r + chi.s * (chi.world_from_formation_rotation() * q))
            .collect();
        let laws = f.agent_laws();
        let u: Vec<Vector2<f64>> = laws
            .iter()
            .map(|law| {
                let nbrs: Vec<Vector2<f64>> = law.neighbors().iter().map(|&j| p[j]).collect();
                law.command(t, p[law.id()], &nbrs)
            })
            .collect();
        // What the plant does with the commands: p += dt u.
        let p_next: Vec<Vector2<f64>> = p.iter().zip(&u).map(|(p, u)| p + dt * u).collect();
        let chi_next = f.reference().at((k + 1) as f64 * dt);
        let zeta = DVector::from_iterator(
            2 * n,
            p.iter().flat_map(|p| {
                let z = chi.formation_from_world(*p);
                [z.x, z.y]
            }),
        );
        let q = q_matrix(f);
        let want = &zeta - dt * (&q * &zeta);
        let size = p.iter().map(|p| p.norm()).fold(0.0, f64::max);
        // zeta is the positions over s: a few ULPs of the positions, in the moving frame.
        let tolerance = 8.0 * f64::EPSILON * size / chi_next.s.min(chi.s);
        for i in 0..n {
            let got = chi_next.formation_from_world(p_next[i]);
            let err = (got - Vector2::new(want[2 * i], want[2 * i + 1])).norm();
            assert!(
                err <= tolerance,
                "dt {dt}, tick {k}, agent {}: |zeta_next - (I - dt Q) zeta| = {err:e} > {tolerance:e}",
                i + 1
            );
        }
        // The step is not trivial: the formation moved and its shape changed.
        assert!(
            (&want - &zeta).norm() > 1e-3,
            "dt {dt}: the static step is not zero"
        );
    }
}

/// With the secant feed-forward the moving formation converges to rounding at any stable dt;
/// with the tangent one it stops at a plateau of first order in dt.
#[test]
fn the_secant_converges_where_the_tangent_plateaus() {
    use formation::ManeuverFeedforward::{Secant, Tangent};
    let residual = |feedforward, dt: f64| {
        let spec = c4v_maneuver(feedforward, dt);
        let setup = spec.build().expect("a valid spec");
        let f = &setup.formation;
        let p = f.euler(&setup.initial, dt, spec.steps);
        let chi = f.reference().at(dt * spec.steps as f64);
        let zeta: Vec<Vector2<f64>> = p.iter().map(|p| chi.formation_from_world(*p)).collect();
        SymmetryMeter::new(f).measure(&zeta).cnv_full
    };
    for dt in [0.02, 0.01, 0.005] {
        let secant = residual(Secant, dt);
        let tangent = residual(Tangent, dt);
        assert!(secant < 1e-9, "secant at dt {dt}: cnv_full {secant:e}");
        assert!(
            tangent > 1e-3 * dt,
            "tangent at dt {dt}: cnv_full {tangent:e}, below its plateau"
        );
    }
}

/// The tangent feed-forward's plateau as `analysis::tangent_plateau` predicts it (first order
/// in dt) against forward Euler of the law, at the end of runs of 80 s and 200 s.
#[test]
fn the_tangent_plateau_is_predicted_to_first_order() {
    use formation::ManeuverFeedforward::Tangent;
    for t_end in [80.0, 200.0] {
        for dt in [0.02, 0.01, 0.005] {
            let mut spec = c4v_maneuver(Tangent, dt);
            spec.steps = (t_end / dt).round() as u64;
            let setup = spec.build().expect("a valid spec");
            let f = &setup.formation;
            let p = f.euler(&setup.initial, dt, spec.steps);
            let chi = f.reference().at(dt * spec.steps as f64);
            let zeta: Vec<Vector2<f64>> = p.iter().map(|p| chi.formation_from_world(*p)).collect();
            let measured = SymmetryMeter::new(f).measure(&zeta).cnv_full;
            let predicted = formation::analysis::tangent_plateau(f, &setup.initial, dt, spec.steps)
                .expect("the rotated maneuver has a plateau");
            let ratio = measured / predicted.cnv_full;
            assert!(
                (ratio - 1.0).abs() < 0.01,
                "t_end {t_end}, dt {dt}: measured cnv_full {measured:e}, predicted {:e} \
                 ({:.4} dt + decay {:e})",
                predicted.cnv_full,
                predicted.per_dt,
                predicted.decay
            );
            // After 200 s the plateau, not the law's decay, is what is left.
            if t_end == 200.0 {
                assert!(predicted.decay < 1e-6 * predicted.cnv_full, "{predicted:?}");
            }
        }
    }
}
