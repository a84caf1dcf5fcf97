//! The quintic spline of least jerk through timed values: a quintic Hermite polynomial per
//! segment, and the knot derivatives that make the whole curve C⁴.
//!
//! Between knots `t_i` and `t_{i+1} = t_i + h` the curve is the quintic fixed by the value,
//! first and second derivative at both ends. Given the values, the knot derivatives
//! `x_i = (v_i, a_i)` are chosen to minimise the integrated squared jerk `∫ ‖y⃛‖² dt` with
//! `v = a = 0` at the two ends. The stationarity conditions are exactly the continuity of the
//! third and fourth derivatives at interior knots, a symmetric positive definite block
//! tridiagonal system (2×2 blocks, one per interior knot) solved here in place by block
//! elimination, no pivoting needed.

use nalgebra::{Matrix2, Vector3};

/// Value, first and second time derivative of a quintic Hermite segment at `tau` (s) after
/// its start, for a segment of duration `h` (s) with end data `(y0, v0, a0)` and `(y1, v1, a1)`
/// (units of `y`, per s, per s²). At `tau = 0` the value is `y0` exactly.
#[allow(clippy::too_many_arguments)]
pub(crate) fn hermite5(
    h: f64,
    y0: &Vector3<f64>,
    v0: &Vector3<f64>,
    a0: &Vector3<f64>,
    y1: &Vector3<f64>,
    v1: &Vector3<f64>,
    a1: &Vector3<f64>,
    tau: f64,
) -> [Vector3<f64>; 3] {
    let s = tau / h;
    let d = y1 - y0;
    let hv0 = v0 * h;
    let hv1 = v1 * h;
    let ha0 = a0 * (h * h);
    let ha1 = a1 * (h * h);
    // Coefficients of the polynomial in s ∈ [0, 1].
    let c1 = hv0;
    let c2 = ha0 * 0.5;
    let c3 = d * 10.0 - hv0 * 6.0 - hv1 * 4.0 - ha0 * 1.5 + ha1 * 0.5;
    let c4 = d * -15.0 + hv0 * 8.0 + hv1 * 7.0 + ha0 * 1.5 - ha1;
    let c5 = d * 6.0 - hv0 * 3.0 - hv1 * 3.0 - ha0 * 0.5 + ha1 * 0.5;
    let y = y0 + (c1 + (c2 + (c3 + (c4 + c5 * s) * s) * s) * s) * s;
    let dy = (c1 + (c2 * 2.0 + (c3 * 3.0 + (c4 * 4.0 + c5 * (5.0 * s)) * s) * s) * s) / h;
    let ddy = (c2 * 2.0 + (c3 * 6.0 + (c4 * 12.0 + c5 * (20.0 * s)) * s) * s) / (h * h);
    [y, dy, ddy]
}

/// The jerk-cost blocks of one segment of duration `h` (s): `A` couples its start knot with
/// itself, `B` its start with its end, `C` its end with itself (unknowns ordered `(v, a)`).
fn blocks(h: f64) -> (Matrix2<f64>, Matrix2<f64>, Matrix2<f64>) {
    let h2 = h * h;
    let h3 = h2 * h;
    let a = Matrix2::new(192.0 / h3, 36.0 / h2, 36.0 / h2, 9.0 / h);
    let b = Matrix2::new(168.0 / h3, -24.0 / h2, 24.0 / h2, -3.0 / h);
    let c = Matrix2::new(192.0 / h3, -36.0 / h2, -36.0 / h2, 9.0 / h);
    (a, b, c)
}

/// Right-hand side contribution `(rv, ra)` of segment `i` (duration `h`, value step `d`) to
/// its start knot (`end = false`) or its end knot (`end = true`).
fn rhs(h: f64, d: &Vector3<f64>, end: bool) -> (Vector3<f64>, Vector3<f64>) {
    let h3 = h * h * h;
    let rv = d * (360.0 / (h3 * h));
    let ra = d * (60.0 / h3);
    if end {
        (rv, -ra)
    } else {
        (rv, ra)
    }
}

/// The inverse of a 2×2 matrix, `None` if it is singular or not finite.
fn inv2(m: &Matrix2<f64>) -> Option<Matrix2<f64>> {
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    let inv = Matrix2::new(m[(1, 1)], -m[(0, 1)], -m[(1, 0)], m[(0, 0)]) / det;
    (det > 0.0 && inv.iter().all(|x| x.is_finite())).then_some(inv)
}

/// Knot derivatives of the least-jerk quintic spline through `y[i]` at times `t[i]`
/// (`t` strictly increasing, `n = t.len() = y.len() ≥ 2`), with `v = a = 0` at both ends.
/// Writes the first derivatives into `v` and the second into `a` (both at least `n` long);
/// `scratch` (at least `n` long) holds the eliminated blocks.
///
/// Returns `false` if the system cannot be solved in floating point (a knot spacing so extreme
/// that a block overflows or loses definiteness), leaving `v` and `a` unspecified.
pub(crate) fn solve_knots(
    t: &[f64],
    y: &[Vector3<f64>],
    v: &mut [Vector3<f64>],
    a: &mut [Vector3<f64>],
    scratch: &mut [Matrix2<f64>],
) -> bool {
    let n = t.len();
    for i in 0..n {
        v[i] = Vector3::zeros();
        a[i] = Vector3::zeros();
    }
    if n < 3 {
        return true;
    }
    // Forward elimination over the interior knots j = 1..n-2: scratch[j] ← (D'_j)⁻¹, and
    // (v_j, a_j) ← the eliminated right-hand side r'_j (rows v and a, columns x, y, z).
    for j in 1..n - 1 {
        let hl = t[j] - t[j - 1];
        let hr = t[j + 1] - t[j];
        let (_, bl, cl) = blocks(hl);
        let (ar, _, _) = blocks(hr);
        let (rv_l, ra_l) = rhs(hl, &(y[j] - y[j - 1]), true);
        let (rv_r, ra_r) = rhs(hr, &(y[j + 1] - y[j]), false);
        let mut d = cl + ar;
        let mut rv = rv_l + rv_r;
        let mut ra = ra_l + ra_r;
        if j > 1 {
            // Row j couples to x_{j-1} through B_{j-1}ᵀ: subtract B_{j-1}ᵀ (D'_{j-1})⁻¹ (·).
            let g = bl.transpose() * scratch[j - 1];
            d -= g * bl;
            rv -= v[j - 1] * g[(0, 0)] + a[j - 1] * g[(0, 1)];
            ra -= v[j - 1] * g[(1, 0)] + a[j - 1] * g[(1, 1)];
        }
        match inv2(&d) {
            Some(inv) => scratch[j] = inv,
            None => return false,
        }
        v[j] = rv;
        a[j] = ra;
    }
    // Back substitution: x_j = (D'_j)⁻¹ (r'_j − B_j x_{j+1}), with x_{n-1} = 0.
    let mut j = n - 2;
    loop {
        let (rv, ra) = if j + 1 < n - 1 {
            let (_, b, _) = blocks(t[j + 1] - t[j]);
            (
                v[j] - (v[j + 1] * b[(0, 0)] + a[j + 1] * b[(0, 1)]),
                a[j] - (v[j + 1] * b[(1, 0)] + a[j + 1] * b[(1, 1)]),
            )
        } else {
            (v[j], a[j])
        };
        let m = scratch[j];
        v[j] = rv * m[(0, 0)] + ra * m[(0, 1)];
        a[j] = rv * m[(1, 0)] + ra * m[(1, 1)];
        if j == 1 {
            break;
        }
        j -= 1;
    }
    v[..n]
        .iter()
        .chain(a[..n].iter())
        .all(|x| x.iter().all(|c| c.is_finite()))
}
