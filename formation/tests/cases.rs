//! The paper's examples, computed independently (`tests/data/*.json`), reproduced to 1e-9.

use formation::FormationSpec;
use formation::analysis::{q_matrix, steady_state};
use formation::{Orientation, SymmetryMeter, Vector2};
use serde_json::Value;

const TOL: f64 = 1e-9;

struct Case {
    json: Value,
    spec: FormationSpec,
}

fn load(name: &str) -> Case {
    let path = format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let json: Value = serde_json::from_str(&text).unwrap();
    let conv = &json["convention"];
    let law = json["law"].as_str().unwrap();
    let mut toml = format!(
        "n = {}\nlaw = \"{law}\"\nphi0 = {:?}\norientation = \"{}\"\ndt = {:?}\nsteps = {}\n\
         removed_edge = {}\ninitial = {}\n",
        json["n"],
        conv["phi0"].as_f64().unwrap(),
        if conv["orientation"].as_i64() == Some(-1) {
            "cw"
        } else {
            "ccw"
        },
        json["dt"].as_f64().unwrap(),
        json["steps"],
        json["removed_edge"],
        json["p0"],
    );
    if let Some(l) = json["leader"].as_u64() {
        toml += &format!("leader = {l}\n");
    }
    if let Some(anchor) = json["anchor"].as_str() {
        toml += &format!("maneuver_anchor = \"{anchor}\"\n[reference]\n");
        for (k, v) in json["trajectory"].as_object().unwrap() {
            toml += &format!("{k} = {v}\n");
        }
    }
    let spec: FormationSpec =
        toml::from_str(&toml).unwrap_or_else(|e| panic!("{name}: {e}\n{toml}"));
    Case { json, spec }
}

fn scale(expected: &Value) -> f64 {
    fn max_abs(v: &Value) -> f64 {
        match v {
            Value::Array(a) => a.iter().map(max_abs).fold(0.0, f64::max),
            Value::Number(x) => x.as_f64().unwrap().abs(),
            _ => 0.0,
        }
    }
    max_abs(expected).max(1.0)
}

fn assert_points(what: &str, got: &[Vector2<f64>], expected: &Value) {
    let rows = expected.as_array().unwrap();
    assert_eq!(got.len(), rows.len(), "{what}: length");
    let tol = TOL * scale(expected);
    for (i, (g, e)) in got.iter().zip(rows).enumerate() {
        let e = Vector2::new(e[0].as_f64().unwrap(), e[1].as_f64().unwrap());
        assert!(
            (g - e).norm() <= tol,
            "{what}: agent {}: got {g:?}, expected {e:?}",
            i + 1
        );
    }
}

fn assert_close(what: &str, got: f64, expected: &Value) {
    let e = expected.as_f64().unwrap();
    assert!(
        (got - e).abs() <= TOL * e.abs().max(1.0),
        "{what}: got {got}, expected {e}"
    );
}

fn assert_matrix2(what: &str, got: &nalgebra::Matrix2<f64>, expected: &Value) {
    for r in 0..2 {
        for c in 0..2 {
            let e = expected[r][c].as_f64().unwrap();
            assert!(
                (got[(r, c)] - e).abs() <= TOL,
                "{what}[{r}][{c}]: got {}, expected {e}",
                got[(r, c)]
            );
        }
    }
}

fn check_static_case(name: &str) {
    let case = load(name);
    let setup = case.spec.build().unwrap();
    let f = &setup.formation;
    let exp = &case.json["expected"];
    let mats = &case.json["matrices"];

    // Tree links in the case's order, and their tau.
    let edges: Vec<(usize, usize)> = f
        .tree()
        .edges()
        .iter()
        .map(|e| (e.i + 1, e.j + 1))
        .collect();
    let case_edges: Vec<(usize, usize)> = case.json["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e[0].as_u64().unwrap() as usize,
                e[1].as_u64().unwrap() as usize,
            )
        })
        .collect();
    assert_eq!(edges, case_edges, "{name}: tree links");
    for (k, tau) in f.edge_taus().iter().enumerate() {
        assert_matrix2(&format!("{name}: edge_tau {k}"), tau, &mats["edge_tau"][k]);
    }
    if !mats["tau_leader"].is_null() {
        let tau_l = f.polygon().self_reflection(f.leader());
        assert_matrix2(&format!("{name}: tau_leader"), &tau_l, &mats["tau_leader"]);
    }
    if let Some(v0) = mats["V0"].as_array() {
        for i in 0..f.n() {
            let x = f.polygon().vertex(i);
            for (d, xv) in [x.x, x.y].into_iter().enumerate() {
                let e = v0[2 * i + d].as_f64().unwrap();
                assert!(
                    (xv - e).abs() <= TOL,
                    "{name}: V0[{}] = {xv}, expected {e}",
                    2 * i + d
                );
            }
        }
    }
    if let Some(q_rows) = mats["Q"].as_array() {
        let q = q_matrix(f);
        for (r, row) in q_rows.iter().enumerate() {
            for (c, e) in row.as_array().unwrap().iter().enumerate() {
                let e = e.as_f64().unwrap();
                assert!(
                    (q[(r, c)] - e).abs() <= TOL,
                    "{name}: Q[{r}][{c}] = {}, expected {e}",
                    q[(r, c)]
                );
            }
        }
    }

    assert_eq!(
        setup.spectrum().null_dim as u64,
        exp["null_dim"].as_u64().unwrap(),
        "{name}: null_dim"
    );
    assert_close(
        &format!("{name}: lambda_min"),
        setup.spectrum().lambda_min,
        &exp["lambda_min_pos"],
    );
    assert_close(
        &format!("{name}: lambda_max"),
        setup.spectrum().lambda_max,
        &exp["lambda_max"],
    );
    assert_eq!(
        case.spec.dt < setup.spectrum().dt_max(),
        exp["euler_stable"].as_bool().unwrap(),
        "{name}: euler_stable"
    );

    let (p_inf, alpha) = steady_state(f, &setup.initial).unwrap();
    assert_points(&format!("{name}: p_inf"), &p_inf, &exp["p_inf"]);
    if !exp["alpha_inf"].is_null() {
        assert_close(&format!("{name}: alpha"), alpha.unwrap(), &exp["alpha_inf"]);
    }

    let p_euler = f.euler(&setup.initial, case.spec.dt, case.spec.steps);
    assert_points(&format!("{name}: p_euler"), &p_euler, &exp["p_euler"]);

    let sym = SymmetryMeter::new(f).measure(&p_euler);
    let edge_key = if f.law().uses_reflections() {
        "edge_reflection_max"
    } else {
        "edge_rotational_max"
    };
    let rel = |e: &Value| 1e-6 * e.as_f64().unwrap().abs() + 1e-12;
    let s = &exp["sym_euler"];
    assert!(
        (sym.edge_max - s[edge_key].as_f64().unwrap()).abs() <= rel(&s[edge_key]),
        "{name}: edge_max {sym:?}"
    );
    assert!(
        (sym.self_max - s["self_max"].as_f64().unwrap()).abs() <= rel(&s["self_max"]),
        "{name}: self_max"
    );
    assert!(
        (sym.cnv_full - s["cnv_full"].as_f64().unwrap()).abs() <= rel(&s["cnv_full"]),
        "{name}: cnv_full"
    );
}

#[test]
fn paper_c4v_augmented() {
    check_static_case("03_n4_paper_c4v_augmented.json");
}

#[test]
fn paper_example_2_rotational() {
    check_static_case("06_n6_paper_ex2_rotational.json");
}

#[test]
fn paper_example_3_free_reflection() {
    check_static_case("07_n6_paper_ex3_free_reflection.json");
}

#[test]
fn paper_example_4_augmented() {
    check_static_case("08_n6_paper_ex4_augmented.json");
}

#[test]
fn paper_maneuver_with_rotated_anchor() {
    let name = "21_n4_maneuver_rotated.json";
    let case = load(name);
    assert_eq!(case.spec.orientation, Orientation::Cw);
    let setup = case.spec.build().unwrap();
    let f = &setup.formation;
    let exp = &case.json["expected"];
    let p_euler = f.euler(&setup.initial, case.spec.dt, case.spec.steps);
    assert_points(&format!("{name}: p_euler"), &p_euler, &exp["p_euler"]);

    let chi0 = f.reference().at(0.0);
    let zeta0: Vec<_> = setup
        .initial
        .iter()
        .map(|p| chi0.formation_from_world(*p))
        .collect();
    assert_points(&format!("{name}: zeta0"), &zeta0, &exp["zeta0"]);
    let (zeta_inf, _) = steady_state(f, &setup.initial).unwrap();
    assert_points(
        &format!("{name}: zeta_inf"),
        &zeta_inf,
        &exp["zeta_inf_if_rotated"],
    );

    // The symmetry residual of the Euler result, in the moving frame.
    let chi = f.reference().at(case.spec.dt * case.spec.steps as f64);
    let zeta: Vec<_> = p_euler
        .iter()
        .map(|p| chi.formation_from_world(*p))
        .collect();
    let sym = SymmetryMeter::new(f).measure(&zeta);
    let e = exp["sym_euler"]["cnv_full"].as_f64().unwrap();
    assert!(
        (sym.cnv_full - e).abs() <= 1e-6 * e,
        "{name}: cnv_full {} vs {e}",
        sym.cnv_full
    );
}
