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
