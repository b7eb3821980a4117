//! What the theory says of a law: the matrix-weighted Laplacian `Q`, its incidence factor `E`,
//! its spectrum, the Euler stability limit and the closed-form limit of the flow.
//!
//! Agents never use `Q`; it is here for analysis and tests.
//!
//! The spectrum is computed from the tree's structure rather than from the dense `2n x 2n`
//! matrix: on a tree with orthogonal link weights, `D^T Q D = L ⊗ I_2 (+ e_l e_l^T ⊗ 2 m m^T)`
//! with `D = diag(S_i)` (the products of `tau` along the path), so after one global rotation the
//! spectrum is that of the scalar path Laplacian `L` (closed form) and of the tridiagonal
//! `L + 2 e_l e_l^T` (Sturm bisection). [`DenseSpectrum`]
//! computes the same figures from `Q` itself, for cross-checks.

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

use crate::geometry::j_matrix;
use crate::law::{Formation, Law, ManeuverAnchor};
use crate::metrics::SymmetryMeter;

/// Eigenvalues below `NULL_TOLERANCE * max(1, lambda_max)` count as zero.
pub const NULL_TOLERANCE: f64 = 1e-9;

/// The figures of a law's spectrum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spectrum {
    /// Dimension of the null space of `Q`.
    pub null_dim: usize,
    /// Smallest nonzero eigenvalue: the exponential convergence rate.
    pub lambda_min: f64,
    /// Largest eigenvalue.
    pub lambda_max: f64,
}

impl Spectrum {
    fn from_eigenvalues(values: impl IntoIterator<Item = f64>) -> Self {
        let mut values: Vec<f64> = values.into_iter().collect();
        values.sort_by(f64::total_cmp);
        let lambda_max = values.last().copied().unwrap_or(0.0);
        let tol = NULL_TOLERANCE * lambda_max.max(1.0);
        let null_dim = values.iter().filter(|v| v.abs() <= tol).count();
        let lambda_min = values.iter().copied().find(|v| *v > tol).unwrap_or(0.0);
        Self {
            null_dim,
            lambda_min,
            lambda_max,
        }
    }

    /// Forward-Euler stability limit `2 / lambda_max`.
    pub fn dt_max(&self) -> f64 {
        2.0 / self.lambda_max
    }

    /// Time for the error to shrink by `1e6`: `ln(1e6) / lambda_min`.
    pub fn time_to_1e6(&self) -> f64 {
        (1e6f64).ln() / self.lambda_min
    }
}

/// The spectrum of the law's `Q` from the tree structure, in O(n) per eigenvalue sought.
pub fn spectrum(formation: &Formation) -> Spectrum {
    let n = formation.n();
    // The path Laplacian's spectrum is known in closed form: 2 - 2 cos(k pi / n).
    let plain: Vec<f64> = (0..n)
        .map(|k| 2.0 - 2.0 * (std::f64::consts::PI * k as f64 / n as f64).cos())
        .collect();
    let plain_max = plain.iter().copied().fold(0.0, f64::max);
    let plain_spectrum = Spectrum::from_eigenvalues(plain.iter().copied());
    if !formation.law().is_anchored() {
        // L ⊗ I_2: every eigenvalue twice.
        return Spectrum {
            null_dim: 2 * plain_spectrum.null_dim,
            ..plain_spectrum
        };
    }
    // L + 2 e_m e_m^T, tridiagonal: Sturm counts and bisection for what is needed.
    let m = formation.tree().path_index(formation.leader());
    let mut diag: Vec<f64> = (0..n)
        .map(|k| if k == 0 || k == n - 1 { 1.0 } else { 2.0 })
        .collect();
    diag[m] += 2.0;
    let anchored = Tridiagonal {
        diag,
        off: vec![-1.0; n - 1],
    };
    let anchored_max = anchored.kth_eigenvalue(n - 1);
    let lambda_max = plain_max.max(anchored_max);
    let tol = NULL_TOLERANCE * lambda_max.max(1.0);
    let anchored_null = anchored.count_below(tol);
    let anchored_min = if anchored_null < n {
        anchored.kth_eigenvalue(anchored_null)
    } else {
        0.0
    };
    let plain_min = plain_spectrum.lambda_min;
    let lambda_min = match (plain_min > tol, anchored_min > tol) {
        (true, true) => plain_min.min(anchored_min),
        (true, false) => plain_min,
        (false, true) => anchored_min,
        (false, false) => 0.0,
    };
    Spectrum {
        null_dim: plain_spectrum.null_dim + anchored_null,
        lambda_min,
        lambda_max,
    }
}

/// A symmetric tridiagonal matrix, for Sturm-sequence eigenvalue bisection.
struct Tridiagonal {
    diag: Vec<f64>,
    off: Vec<f64>,
}

impl Tridiagonal {
    /// Number of eigenvalues strictly below `x` (Sturm count of the LDL^T pivots).
    fn count_below(&self, x: f64) -> usize {
        let mut count = 0;
        let mut pivot = 1.0;
        for (k, a) in self.diag.iter().enumerate() {
            let coupling = if k == 0 {
                0.0
            } else {
                self.off[k - 1] * self.off[k - 1] / pivot
            };
            pivot = a - x - coupling;
            if pivot == 0.0 {
                pivot = -f64::EPSILON * (a.abs() + x.abs() + 1.0);
            }
            if pivot < 0.0 {
                count += 1;
            }
        }
        count
    }

    /// The `k`-th smallest eigenvalue (0-based), by bisection inside the Gershgorin bounds.
    fn kth_eigenvalue(&self, k: usize) -> f64 {
        let n = self.diag.len();
        let radius = |i: usize| {
            let left = if i > 0 { self.off[i - 1].abs() } else { 0.0 };
            let right = if i + 1 < n { self.off[i].abs() } else { 0.0 };
            left + right
        };
        let mut lo = (0..n)
            .map(|i| self.diag[i] - radius(i))
            .fold(f64::INFINITY, f64::min);
        let mut hi = (0..n)
            .map(|i| self.diag[i] + radius(i))
            .fold(f64::NEG_INFINITY, f64::max);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if self.count_below(mid) > k {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

/// The block formula: `[Q]_ii = d(i) I (+ I - tau_l)`, `[Q]_ij = -tau(g_ji)`, `[Q]_ji = -tau(g_ji)^T`.
pub fn q_matrix(formation: &Formation) -> DMatrix<f64> {
    let n = formation.n();
    let mut q = DMatrix::<f64>::zeros(2 * n, 2 * n);
    let block = |q: &mut DMatrix<f64>, r: usize, c: usize, m: &Matrix2<f64>| {
        let mut view = q.fixed_view_mut::<2, 2>(2 * r, 2 * c);
        view += m;
    };
    for (e, tau) in formation.tree().edges().iter().zip(formation.edge_taus()) {
        block(&mut q, e.i, e.i, &Matrix2::identity());
        block(&mut q, e.j, e.j, &Matrix2::identity());
        block(&mut q, e.i, e.j, &(-tau));
        block(&mut q, e.j, e.i, &(-tau.transpose()));
    }
    if let Some(a) = formation.anchor() {
        block(&mut q, formation.leader(), formation.leader(), &a);
    }
    q
}

/// The matrix-weighted incidence `E` (`2n x 2(n-1)`): column block `k` of link `(i, j)` holds
/// `I` at row block `i` and `-tau(g_ji)^T` at row block `j`, so that `E^T p` stacks the link
/// residuals `p_i - tau(g_ji) p_j` and `Q = E E^T` (plus the anchor block).
pub fn incidence_matrix(formation: &Formation) -> DMatrix<f64> {
    let n = formation.n();
    let edges = formation.tree().edges();
    let mut e = DMatrix::<f64>::zeros(2 * n, 2 * edges.len());
    for (k, (edge, tau)) in edges.iter().zip(formation.edge_taus()).enumerate() {
        e.fixed_view_mut::<2, 2>(2 * edge.i, 2 * k)
            .copy_from(&Matrix2::identity());
        e.fixed_view_mut::<2, 2>(2 * edge.j, 2 * k)
            .copy_from(&(-tau.transpose()));
    }
    e
}

/// The spectrum computed from the dense `Q` (O(n^3)); for cross-checks and small `n`.
pub struct DenseSpectrum;

impl DenseSpectrum {
    pub fn of(q: &DMatrix<f64>) -> (Spectrum, DVector<f64>) {
        let values = q.clone().symmetric_eigenvalues();
        (Spectrum::from_eigenvalues(values.iter().copied()), values)
    }
}

/// `S_i`: the product of link `tau`s along the tree path from the path's first agent, so that
/// every configuration in the null space of the link constraints is `p_i = S_i q`.
pub fn path_transports(formation: &Formation) -> Vec<Matrix2<f64>> {
    let n = formation.n();
    let mut s = vec![Matrix2::identity(); n];
    for (e, tau) in formation.tree().edges().iter().zip(formation.edge_taus()) {
        // p_i = tau p_j  =>  p_j = tau^T p_i.
        s[e.j] = tau.transpose() * s[e.i];
    }
    s
}

/// The closed-form limit of the static laws' flow from `p0`, and the scale `alpha` of anchored
/// laws (`p_i(inf) = alpha x_i`).
///
/// For the maneuver law this is the limit of the moving-frame coordinates `zeta` from `zeta(0)`
/// (the rotated anchor makes `zeta' = -Q(R_s) zeta`); it is `None` for the other anchors, whose
/// moving-frame flow is not that of a fixed `Q`.
pub fn steady_state(
    formation: &Formation,
    p0: &[Vector2<f64>],
) -> Option<(Vec<Vector2<f64>>, Option<f64>)> {
    let n = formation.n();
    match formation.law() {
        Law::Augmented => Some(anchored_limit(formation, p0)),
        Law::Maneuver => match formation.maneuver_anchor() {
            ManeuverAnchor::Rotated => {
                let chi = formation.reference().at(0.0);
                let zeta0: Vec<_> = p0.iter().map(|p| chi.formation_from_world(*p)).collect();
                Some(anchored_limit(formation, &zeta0))
            }
            ManeuverAnchor::Fixed | ManeuverAnchor::None => None,
        },
        Law::Rotational | Law::FreeReflection => {
            let s = path_transports(formation);
            let q: Vector2<f64> = s
                .iter()
                .zip(p0)
                .map(|(s_k, p_k)| s_k.transpose() * p_k)
                .sum::<Vector2<f64>>()
                / n as f64;
            Some((s.iter().map(|s_i| s_i * q).collect(), None))
        }
    }
}

fn anchored_limit(formation: &Formation, p0: &[Vector2<f64>]) -> (Vec<Vector2<f64>>, Option<f64>) {
    let polygon = formation.polygon();
    let n = formation.n();
    let alpha = (0..n).map(|k| polygon.vertex(k).dot(&p0[k])).sum::<f64>() / n as f64;
    (
        (0..n).map(|i| alpha * polygon.vertex(i)).collect(),
        Some(alpha),
    )
}

/// What forward Euler of the maneuver law with the tangent feed-forward leaves of the moving
/// formation's symmetry error at the last tick, to first order in `dt`.
///
/// With `W = s R(theta)`, `G = omega J + alpha I` (so `W' = G W`) and `a = r''`, one tangent
/// step moves the moving-frame coordinates by
/// `zeta_{k+1} = (I - dt Q) zeta_k + dt^2 f_k + O(dt^3)`,
/// `f = G Q zeta - (G^2 + G') zeta / 2 - W^{-1} a / 2` (per agent; the last term the same for
/// all): the step follows the reference's tangent, and the reference curves away from it by
/// `O(dt^2)`. Writing `zeta = zeta0 + dt eta`, `zeta0' = -Q zeta0` is the law's own decay and
/// `eta' = -Q eta + f(zeta0)` the error it is driven by, which `Q` keeps at `O(1)`: the
/// symmetry error settles at `dt cnv_full(eta)`, first order in `dt`, and follows the
/// reference's rates rather than falling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TangentPlateau {
    /// The predicted `cnv_full` at the last tick: of `zeta0 + dt eta` there.
    pub cnv_full: f64,
    /// `cnv_full(eta)` at the last tick: the plateau over `dt`.
    pub per_dt: f64,
    /// `cnv_full(zeta0)` at the last tick: what the law's own decay leaves.
    pub decay: f64,
}

/// `out = Q z`, with `Q` applied link by link (O(n)).
fn apply_q(formation: &Formation, z: &[Vector2<f64>], out: &mut [Vector2<f64>]) {
    out.fill(Vector2::zeros());
    for (e, tau) in formation.tree().edges().iter().zip(formation.edge_taus()) {
        out[e.i] += z[e.i] - tau * z[e.j];
        out[e.j] += z[e.j] - tau.transpose() * z[e.i];
    }
    if let Some(a) = formation.anchor() {
        let l = formation.leader();
        out[l] += a * z[l];
    }
}

/// The tangent feed-forward's first-order plateau for a run of `steps` steps of `dt` from
/// `p0` (see [`TangentPlateau`]), integrated with RK4. `None` unless the law is the maneuver
/// law with the rotated anchor, the one whose moving-frame flow is that of a fixed `Q`.
pub fn tangent_plateau(
    formation: &Formation,
    p0: &[Vector2<f64>],
    dt: f64,
    steps: u64,
) -> Option<TangentPlateau> {
    if formation.law() != Law::Maneuver || formation.maneuver_anchor() != ManeuverAnchor::Rotated {
        return None;
    }
    let n = formation.n();
    let reference = formation.reference();
    let t_end = dt * steps as f64;
    // RK4 is stable for h lambda_max < 2.78 and accurate to h^4 here.
    let h_max = dt.min(1.0 / spectrum(formation).lambda_max);
    let substeps = (t_end / h_max).ceil().max(1.0) as u64;
    let h = t_end / substeps as f64;
    let chi0 = reference.at(0.0);
    // The state: zeta0 in the first n entries, eta in the last n.
    let mut y: Vec<Vector2<f64>> = p0
        .iter()
        .map(|p| chi0.formation_from_world(*p))
        .chain(std::iter::repeat_n(Vector2::zeros(), n))
        .collect();
    let mut q = vec![Vector2::zeros(); n];
    let mut derivative = |t: f64, y: &[Vector2<f64>], dy: &mut [Vector2<f64>]| {
        let (zeta0, eta) = y.split_at(n);
        let (dzeta0, deta) = dy.split_at_mut(n);
        let chi = reference.at(t);
        let (acc, omega_dot, alpha_dot) = reference.rate_derivatives_at(t);
        let g = chi.omega * j_matrix() + chi.alpha * Matrix2::identity();
        let g_dot = omega_dot * j_matrix() + alpha_dot * Matrix2::identity();
        let curve = 0.5 * (g * g + g_dot);
        let translation = 0.5 * chi.world_from_formation_rotation().transpose() * acc / chi.s;
        apply_q(formation, zeta0, &mut q);
        for i in 0..n {
            dzeta0[i] = -q[i];
            deta[i] = g * q[i] - curve * zeta0[i] - translation;
        }
        apply_q(formation, eta, &mut q);
        for (d, q_i) in deta.iter_mut().zip(&q) {
            *d -= q_i;
        }
    };
    let len = 2 * n;
    let (mut k1, mut k2, mut k3, mut k4, mut tmp) = (
        vec![Vector2::zeros(); len],
        vec![Vector2::zeros(); len],
        vec![Vector2::zeros(); len],
        vec![Vector2::zeros(); len],
        vec![Vector2::zeros(); len],
    );
    for k in 0..substeps {
        let t = k as f64 * h;
        derivative(t, &y, &mut k1);
        for i in 0..len {
            tmp[i] = y[i] + 0.5 * h * k1[i];
        }
        derivative(t + 0.5 * h, &tmp, &mut k2);
        for i in 0..len {
            tmp[i] = y[i] + 0.5 * h * k2[i];
        }
        derivative(t + 0.5 * h, &tmp, &mut k3);
        for i in 0..len {
            tmp[i] = y[i] + h * k3[i];
        }
        derivative(t + h, &tmp, &mut k4);
        for i in 0..len {
            y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
    let meter = SymmetryMeter::new(formation);
    let (zeta0, eta) = y.split_at(n);
    let predicted: Vec<Vector2<f64>> = zeta0.iter().zip(eta).map(|(z, e)| z + dt * e).collect();
    Some(TangentPlateau {
        cnv_full: meter.measure(&predicted).cnv_full,
        per_dt: meter.measure(eta).cnv_full,
        decay: meter.measure(zeta0).cnv_full,
    })
}
