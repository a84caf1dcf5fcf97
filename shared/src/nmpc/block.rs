//! Dense kernels on 6×6 blocks stored row-major as `[[f64; 6]; 6]`: the arithmetic of the
//! relinearised Riccati recursion. Fixed-size loops with the output row held in registers,
//! which the compiler unrolls and vectorises (about 0.1 M instructions fewer per rebuild at
//! N = 20 than the generic small-matrix products).

// Index loops read as the formulas they implement (triangular ranges, paired indices).
#![allow(clippy::needless_range_loop)]

/// A 6×6 block, `m[row][col]`.
pub(crate) type Block = [[f64; 6]; 6];

/// The zero block.
pub(crate) const ZERO: Block = [[0.0; 6]; 6];

/// From a column-major nalgebra matrix.
#[inline(always)]
pub(crate) fn from_matrix(m: &nalgebra::Matrix6<f64>) -> Block {
    let mut b = ZERO;
    for (c, col) in m.as_slice().chunks_exact(6).enumerate() {
        for (r, v) in col.iter().enumerate() {
            b[r][c] = *v;
        }
    }
    b
}

/// To a column-major nalgebra matrix.
#[cfg(test)]
pub(crate) fn to_matrix(b: &Block) -> nalgebra::Matrix6<f64> {
    let mut m = nalgebra::Matrix6::zeros();
    for (c, col) in m.as_mut_slice().chunks_exact_mut(6).enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = b[r][c];
        }
    }
    m
}

/// `c += a·b`.
#[inline(always)]
pub(crate) fn mul_add(c: &mut Block, a: &Block, b: &Block) {
    for (ci, ai) in c.iter_mut().zip(a.iter()) {
        let mut row = *ci;
        for (aik, bk) in ai.iter().zip(b.iter()) {
            for j in 0..6 {
                row[j] += aik * bk[j];
            }
        }
        *ci = row;
    }
}

/// `c += aᵀ·b`.
#[inline(always)]
pub(crate) fn tr_mul_add(c: &mut Block, a: &Block, b: &Block) {
    tr_row_add::<0, 6, 0>(c, a, b);
    tr_row_add::<1, 6, 0>(c, a, b);
    tr_row_add::<2, 6, 0>(c, a, b);
    tr_row_add::<3, 6, 0>(c, a, b);
    tr_row_add::<4, 6, 0>(c, a, b);
    tr_row_add::<5, 6, 0>(c, a, b);
}

/// `c += x·F` for `F` a Cayley-step Jacobian block (`∂ψ⊙'/∂ψ⊙` or `∂ψ⊙'/∂V⊙`), whose
/// lower-left 3×3 is zero (`η'` depends on neither `ξ` nor `v`).
#[inline(always)]
pub(crate) fn mul_add_f(c: &mut Block, x: &Block, f: &Block) {
    for (ci, xi) in c.iter_mut().zip(x.iter()) {
        let mut row = *ci;
        for l in 0..3 {
            for j in 0..6 {
                row[j] += xi[l] * f[l][j];
            }
        }
        for l in 3..6 {
            for j in 3..6 {
                row[j] += xi[l] * f[l][j];
            }
        }
        *ci = row;
    }
}

/// `c += Fᵀ·x` for `F` as in [`mul_add_f`] (`F[k][i] = 0` for `k ≥ 3`, `i < 3`).
#[inline(always)]
pub(crate) fn f_tr_mul_add(c: &mut Block, f: &Block, x: &Block) {
    tr_row_add::<0, 3, 0>(c, f, x);
    tr_row_add::<1, 3, 0>(c, f, x);
    tr_row_add::<2, 3, 0>(c, f, x);
    tr_row_add::<3, 6, 0>(c, f, x);
    tr_row_add::<4, 6, 0>(c, f, x);
    tr_row_add::<5, 6, 0>(c, f, x);
}

/// Row `I` of `c += aᵀ·b` over `k < KN` (the non-zero rows of `a` in column `I`), entries
/// `j ≥ J0` only. Const bounds, so that every loop unrolls.
#[inline(always)]
fn tr_row_add<const I: usize, const KN: usize, const J0: usize>(
    c: &mut Block,
    a: &Block,
    b: &Block,
) {
    let mut row = c[I];
    for k in 0..KN {
        let aki = a[k][I];
        for j in J0..6 {
            row[j] += aki * b[k][j];
        }
    }
    c[I] = row;
}

/// Row `I` of `c += a·b`, entries `j ≥ J0` only.
#[inline(always)]
fn row_add<const I: usize, const J0: usize>(c: &mut Block, a: &Block, b: &Block) {
    let mut row = c[I];
    for k in 0..6 {
        let aik = a[I][k];
        for j in J0..6 {
            row[j] += aik * b[k][j];
        }
    }
    c[I] = row;
}

/// Row `3 + I` of `c += Gᵀ·x` (`G` as in [`mul_g_add`]), entries `j ≥ 3 + I` only.
#[inline(always)]
fn g_upper_row_add<const I: usize>(c: &mut Block, g: &[[f64; 3]; 3], x: &Block) {
    let mut row = c[3 + I];
    for l in 0..3 {
        let gli = g[l][I];
        for j in 3 + I..6 {
            row[j] += gli * x[l][j];
        }
    }
    c[3 + I] = row;
}

/// [`f_tr_mul_add`] on and above the diagonal only (for a symmetric sum completed by
/// [`mirror_upper`]).
#[inline(always)]
pub(crate) fn f_tr_mul_add_upper(c: &mut Block, f: &Block, x: &Block) {
    tr_row_add::<0, 3, 0>(c, f, x);
    tr_row_add::<1, 3, 1>(c, f, x);
    tr_row_add::<2, 3, 2>(c, f, x);
    tr_row_add::<3, 6, 3>(c, f, x);
    tr_row_add::<4, 6, 4>(c, f, x);
    tr_row_add::<5, 6, 5>(c, f, x);
}

/// [`g_tr_mul_add`] on and above the diagonal only.
#[inline(always)]
pub(crate) fn g_tr_mul_add_upper(c: &mut Block, g: &[[f64; 3]; 3], x: &Block) {
    g_upper_row_add::<0>(c, g, x);
    g_upper_row_add::<1>(c, g, x);
    g_upper_row_add::<2>(c, g, x);
}

/// [`mul_add`] on and above the diagonal only.
#[inline(always)]
pub(crate) fn mul_add_upper(c: &mut Block, a: &Block, b: &Block) {
    row_add::<0, 0>(c, a, b);
    row_add::<1, 1>(c, a, b);
    row_add::<2, 2>(c, a, b);
    row_add::<3, 3>(c, a, b);
    row_add::<4, 4>(c, a, b);
    row_add::<5, 5>(c, a, b);
}

/// The lower triangle set from the upper one: completes a symmetric block whose products were
/// formed on and above the diagonal.
#[inline(always)]
pub(crate) fn mirror_upper(c: &mut Block) {
    for i in 1..6 {
        for j in 0..i {
            c[i][j] = c[j][i];
        }
    }
}

/// `aᵀ`.
#[inline(always)]
pub(crate) fn transpose(a: &Block) -> Block {
    let mut t = ZERO;
    for i in 0..6 {
        for j in 0..6 {
            t[j][i] = a[i][j];
        }
    }
    t
}

/// `a·v`.
#[inline(always)]
pub(crate) fn mat_vec(a: &Block, v: &[f64; 6]) -> [f64; 6] {
    let mut out = [0.0; 6];
    for (o, ai) in out.iter_mut().zip(a.iter()) {
        let mut s = 0.0;
        for j in 0..6 {
            s += ai[j] * v[j];
        }
        *o = s;
    }
    out
}

/// `out += aᵀ·v`.
#[inline(always)]
pub(crate) fn tr_mat_vec_add(out: &mut [f64; 6], a: &Block, v: &[f64; 6]) {
    let mut o = *out;
    for (ai, vi) in a.iter().zip(v.iter()) {
        for (oj, aij) in o.iter_mut().zip(ai.iter()) {
            *oj += aij * vi;
        }
    }
    *out = o;
}

/// Whether the sum of every entry of the blocks is finite: a NaN or infinite entry makes it
/// non-finite (so does an overflowing sum of huge entries, which is as unusable).
#[inline(always)]
pub(crate) fn sum_is_finite(blocks: &[&Block]) -> bool {
    let mut s = 0.0;
    for b in blocks {
        for row in b.iter() {
            for v in row {
                s += v;
            }
        }
    }
    s.is_finite()
}

/// `c += x·G` for `G` the block with the 3×3 `g` at rows 0..3, columns 3..6.
#[inline(always)]
pub(crate) fn mul_g_add(c: &mut Block, x: &Block, g: &[[f64; 3]; 3]) {
    for (ci, xi) in c.iter_mut().zip(x.iter()) {
        let mut tail = [ci[3], ci[4], ci[5]];
        for l in 0..3 {
            for j in 0..3 {
                tail[j] += xi[l] * g[l][j];
            }
        }
        ci[3..].copy_from_slice(&tail);
    }
}

/// `c += Gᵀ·x` for `G` as in [`mul_g_add`].
#[inline(always)]
pub(crate) fn g_tr_mul_add(c: &mut Block, g: &[[f64; 3]; 3], x: &Block) {
    for i in 0..3 {
        let mut row = c[3 + i];
        for l in 0..3 {
            let gli = g[l][i];
            for j in 0..6 {
                row[j] += gli * x[l][j];
            }
        }
        c[3 + i] = row;
    }
}

/// `a + b`.
#[inline(always)]
pub(crate) fn add(a: &Block, b: &Block) -> Block {
    let mut c = *a;
    for i in 0..6 {
        for j in 0..6 {
            c[i][j] += b[i][j];
        }
    }
    c
}

/// `s·a`.
#[inline(always)]
pub(crate) fn scale(a: &Block, s: f64) -> Block {
    let mut c = *a;
    for row in c.iter_mut() {
        for v in row.iter_mut() {
            *v *= s;
        }
    }
    c
}

/// `(a + aᵀ)/2`.
#[inline(always)]
pub(crate) fn symmetric(a: &Block) -> Block {
    let mut c = *a;
    for i in 0..6 {
        for j in 0..i {
            let m = 0.5 * (a[i][j] + a[j][i]);
            c[i][j] = m;
            c[j][i] = m;
        }
    }
    c
}

/// The inverse of the symmetric block `s` reduced to the indices with `free[i] != 0` (the
/// others get zero rows and columns), by a Cholesky factorisation; `None` when the reduced
/// block is not positive definite.
#[inline(always)]
pub(crate) fn reduced_spd_inverse(s: &Block, free: &[f64; 6]) -> Option<Block> {
    // Cholesky factor L (lower) of the reduced block, identity on the removed indices.
    let mut l = ZERO;
    for j in 0..6 {
        if free[j] == 0.0 {
            l[j][j] = 1.0;
            continue;
        }
        let mut d = s[j][j];
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        if d.is_nan() || d <= 0.0 {
            return None;
        }
        let djj = libm::sqrt(d);
        l[j][j] = djj;
        let inv = 1.0 / djj;
        for i in j + 1..6 {
            if free[i] == 0.0 {
                continue;
            }
            let mut v = s[i][j];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v * inv;
        }
    }
    // W = L⁻¹ (lower), then S⁻¹ = Wᵀ W.
    let mut w = ZERO;
    for j in 0..6 {
        w[j][j] = 1.0 / l[j][j];
        for i in j + 1..6 {
            let mut v = 0.0;
            for k in j..i {
                v -= l[i][k] * w[k][j];
            }
            w[i][j] = v / l[i][i];
        }
    }
    let mut inv = ZERO;
    for i in 0..6 {
        for j in 0..=i {
            let mut v = 0.0;
            for k in i..6 {
                v += w[k][i] * w[k][j];
            }
            inv[i][j] = v;
            inv[j][i] = v;
        }
    }
    for i in (0..6).filter(|&i| free[i] == 0.0) {
        for j in 0..6 {
            inv[i][j] = 0.0;
            inv[j][i] = 0.0;
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix6;

    fn sample(seed: f64) -> Block {
        let mut b = ZERO;
        for i in 0..6 {
            for j in 0..6 {
                b[i][j] = libm::sin(seed + 1.3 * i as f64 + 0.7 * j as f64 * (i as f64 + 1.0));
            }
        }
        b
    }

    #[test]
    fn products_match_nalgebra() {
        let (a, b) = (sample(0.2), sample(1.9));
        let (na, nb) = (to_matrix(&a), to_matrix(&b));
        let mut c = ZERO;
        mul_add(&mut c, &a, &b);
        assert!((to_matrix(&c) - na * nb).amax() < 1e-14);
        let mut c = ZERO;
        tr_mul_add(&mut c, &a, &b);
        assert!((to_matrix(&c) - na.transpose() * nb).amax() < 1e-14);
        let g = [[0.3, -1.0, 2.0], [0.5, 0.25, -0.75], [1.5, 0.0, 0.1]];
        let mut ng = Matrix6::zeros();
        for r in 0..3 {
            for c in 0..3 {
                ng[(r, 3 + c)] = g[r][c];
            }
        }
        let mut c = ZERO;
        mul_g_add(&mut c, &a, &g);
        assert!((to_matrix(&c) - na * ng).amax() < 1e-14);
        let mut c = ZERO;
        g_tr_mul_add(&mut c, &g, &a);
        assert!((to_matrix(&c) - ng.transpose() * na).amax() < 1e-14);
        assert_eq!(from_matrix(&na), a);
    }

    /// The kernels that exploit structure (the zero lower-left block of a Cayley-step Jacobian,
    /// upper triangles of symmetric sums) against plain nalgebra products.
    #[test]
    fn structured_products_match_nalgebra() {
        let (a, x) = (sample(0.6), sample(2.3));
        let mut f = sample(1.1);
        for row in f.iter_mut().skip(3) {
            row[..3].fill(0.0);
        }
        let (na, nx, nf) = (to_matrix(&a), to_matrix(&x), to_matrix(&f));
        let c0 = sample(3.7);
        let nc0 = to_matrix(&c0);
        let mut c = c0;
        mul_add_f(&mut c, &x, &f);
        assert!((to_matrix(&c) - (nc0 + nx * nf)).amax() < 1e-14);
        let mut c = c0;
        f_tr_mul_add(&mut c, &f, &x);
        assert!((to_matrix(&c) - (nc0 + nf.transpose() * nx)).amax() < 1e-14);
        // Upper variants: equal on and above the diagonal, the lower part untouched.
        let g = [[0.3, -1.0, 2.0], [0.5, 0.25, -0.75], [1.5, 0.0, 0.1]];
        let mut ng = Matrix6::zeros();
        for r in 0..3 {
            for c in 0..3 {
                ng[(r, 3 + c)] = g[r][c];
            }
        }
        let cases: [(Block, nalgebra::Matrix6<f64>); 3] = [
            (
                {
                    let mut c = c0;
                    f_tr_mul_add_upper(&mut c, &f, &x);
                    c
                },
                nc0 + nf.transpose() * nx,
            ),
            (
                {
                    let mut c = c0;
                    g_tr_mul_add_upper(&mut c, &g, &x);
                    c
                },
                nc0 + ng.transpose() * nx,
            ),
            (
                {
                    let mut c = c0;
                    mul_add_upper(&mut c, &a, &x);
                    c
                },
                nc0 + na * nx,
            ),
        ];
        for (got, want) in cases {
            for i in 0..6 {
                for j in 0..6 {
                    let expect = if j >= i { want[(i, j)] } else { c0[i][j] };
                    assert!((got[i][j] - expect).abs() < 1e-14, "({i},{j})");
                }
            }
            let mut m = got;
            mirror_upper(&mut m);
            for i in 0..6 {
                for j in 0..6 {
                    assert_eq!(m[i][j], got[i.min(j)][i.max(j)]);
                }
            }
        }
        assert_eq!(to_matrix(&transpose(&a)), na.transpose());
        let v = [0.5, -1.0, 2.0, 0.25, -0.75, 1.5];
        let nv = nalgebra::Vector6::from(v);
        let mv = mat_vec(&a, &v);
        assert!((nalgebra::Vector6::from(mv) - na * nv).amax() < 1e-14);
        let mut tv = v;
        tr_mat_vec_add(&mut tv, &a, &v);
        assert!((nalgebra::Vector6::from(tv) - (nv + na.transpose() * nv)).amax() < 1e-14);
        assert!(sum_is_finite(&[&a, &x]));
        let mut bad = a;
        bad[4][1] = f64::NAN;
        assert!(!sum_is_finite(&[&x, &bad]));
        bad[4][1] = f64::INFINITY;
        assert!(!sum_is_finite(&[&bad]));
    }

    #[test]
    fn reduced_inverse_inverts_the_free_block() {
        let a = to_matrix(&sample(0.4));
        let s = a * a.transpose() + Matrix6::identity() * 0.5;
        let all = [1.0; 6];
        let inv = to_matrix(&reduced_spd_inverse(&from_matrix(&s), &all).unwrap());
        assert!((inv * s - Matrix6::identity()).amax() < 1e-12);
        let free = [1.0, 0.0, 1.0, 1.0, 0.0, 1.0];
        let inv = to_matrix(&reduced_spd_inverse(&from_matrix(&s), &free).unwrap());
        // On the free indices, inv·s restricted is the identity; removed rows/columns are zero.
        let idx: [usize; 4] = [0, 2, 3, 5];
        for &i in &idx {
            for &j in &idx {
                let v: f64 = idx.iter().map(|&k| inv[(i, k)] * s[(k, j)]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        for j in 0..6 {
            assert_eq!(inv[(1, j)], 0.0);
            assert_eq!(inv[(j, 4)], 0.0);
        }
        let mut bad = from_matrix(&s);
        bad[2][2] = -1.0;
        assert!(reduced_spd_inverse(&bad, &all).is_none());
    }
}
