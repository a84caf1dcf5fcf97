//! Applying the gains: `H⁻¹x` by the Riccati sweeps of the reference or the rebuilt model, and
//! the Schur-complement update that removes inputs turned active since the build.

use nalgebra::Vector6;

use super::{block, LqPreconditioner, ModelStore, SCHUR_MAX};

impl<const N: usize, S: ModelStore<N>> LqPreconditioner<N, S> {
    /// Prepare [`Self::apply`] for the free mask `free` after a [`Self::rebuild_at`]: inputs
    /// free at the build and active now are removed from the model exactly, by the
    /// Schur-complement update of active-set methods, `H_F'⁻¹ = [H_F⁻¹ − C M⁻¹ Cᵀ]_F'` with
    /// `C = H_F⁻¹E` (one application per such input) and `M = EᵀH_F⁻¹E`. More than
    /// [`SCHUR_MAX`] of them (or a numerically indefinite `M`): they are only masked out.
    /// `kappa` is scratch.
    // Triangular index ranges read as the factorisation they implement.
    #[allow(clippy::needless_range_loop)]
    pub(crate) fn prepare(&mut self, free: &[Vector6<f64>; N], kappa: &mut [Vector6<f64>; N]) {
        if !self.time_varying {
            return;
        }
        let Some(tv) = self.tv.get_mut() else {
            return;
        };
        // The inputs to remove, in stage order.
        let mut idx = [(0usize, 0usize); SCHUR_MAX];
        let mut len = 0;
        for (k, (removed, now)) in tv.released.iter().zip(free.iter()).enumerate() {
            for i in 0..6 {
                if removed[i] == 0.0 && now[i] == 0.0 {
                    if len == SCHUR_MAX {
                        tv.schur_len = 0;
                        return;
                    }
                    idx[len] = (k, i);
                    len += 1;
                }
            }
        }
        let current = tv.schur_slots[..tv.schur_len]
            .iter()
            .map(|&s| tv.col_idx[s]);
        if current.eq(idx[..len].iter().copied()) {
            return;
        }
        tv.schur_len = 0;
        // A column per input, computed once per build; a cached column no longer needed makes
        // room when the cache is full.
        let mut slots = [0usize; SCHUR_MAX];
        for (a, j) in idx[..len].iter().enumerate() {
            let Some(tv) = self.tv.get() else {
                return;
            };
            let slot = match tv.col_idx[..tv.col_n].iter().position(|c| c == j) {
                Some(s) => s,
                None => {
                    let s = if tv.col_n < SCHUR_MAX {
                        tv.col_n
                    } else {
                        let Some(s) =
                            (0..SCHUR_MAX).find(|s| !idx[..len].contains(&tv.col_idx[*s]))
                        else {
                            return;
                        };
                        s
                    };
                    let mut col = [Vector6::zeros(); N];
                    col[j.0][j.1] = 1.0;
                    let built = tv
                        .released
                        .map(|r| r.map(|v| if v == 0.0 { 1.0 } else { 0.0 }));
                    self.apply_model(&built, &mut col, kappa, &mut [0.0; SCHUR_MAX]);
                    let Some(tv) = self.tv.get_mut() else {
                        return;
                    };
                    if s == tv.col_n {
                        tv.col_n += 1;
                    }
                    tv.cols[s] = col;
                    tv.col_idx[s] = *j;
                    s
                }
            };
            slots[a] = slot;
        }
        let Some(tv) = self.tv.get_mut() else {
            return;
        };
        // M and its Cholesky factor.
        let mut l = [[0.0f64; SCHUR_MAX]; SCHUR_MAX];
        for a in 0..len {
            for b in 0..=a {
                let (kb, ib) = idx[b];
                let mut v = tv.cols[slots[a]][kb][ib];
                for c in 0..b {
                    v -= l[a][c] * l[b][c];
                }
                if a == b {
                    if v.is_nan() || v <= 0.0 {
                        return;
                    }
                    l[a][a] = libm::sqrt(v);
                } else {
                    l[a][b] = v / l[b][b];
                }
            }
        }
        tv.schur_slots = slots;
        tv.schur_chol = l;
        tv.schur_len = len;
    }

    /// `x ← free ⊙ H⁻¹ (free ⊙ x)`; `kappa` is scratch. After a [`Self::rebuild_at`], `H` is
    /// the model reduced to `free` as far as [`Self::prepare`] was called for it.
    // Triangular index ranges read as the substitutions they implement.
    #[allow(clippy::needless_range_loop)]
    pub(crate) fn apply(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        kappa: &mut [Vector6<f64>; N],
    ) {
        if let Some(tv) = self.tv.get().filter(|_| self.time_varying) {
            let len = tv.schur_len;
            let mut w = [0.0f64; SCHUR_MAX];
            self.apply_model(free, x, kappa, &mut w);
            if len == 0 {
                return;
            }
            // v = M⁻¹w (w: the model's output at the removed inputs), x −= C v on `free`.
            let l = &tv.schur_chol;
            let mut v = [0.0f64; SCHUR_MAX];
            for a in 0..len {
                let mut s = w[a];
                for c in 0..a {
                    s -= l[a][c] * v[c];
                }
                v[a] = s / l[a][a];
            }
            for a in (0..len).rev() {
                let mut s = v[a];
                for c in a + 1..len {
                    s -= l[c][a] * v[c];
                }
                v[a] = s / l[a][a];
            }
            for (va, &slot) in v[..len].iter().zip(tv.schur_slots.iter()) {
                let col = &tv.cols[slot];
                for k in 0..N {
                    x[k] -= free[k].component_mul(&col[k]) * *va;
                }
            }
            return;
        }
        self.apply_reference(free, x, kappa);
    }

    /// The time-varying model of [`Self::rebuild_at`]: `x ← free ⊙ H_F⁻¹ (free ⊙ x)` plus the
    /// diagonal scaling of released inputs; `w` receives the unmasked output at the inputs of
    /// the Schur correction.
    // Index loops read as the block formulas they implement.
    #[allow(clippy::needless_range_loop)]
    fn apply_model(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        kappa: &mut [Vector6<f64>; N],
        w: &mut [f64; SCHUR_MAX],
    ) {
        let Some(tv) = self.tv.get() else {
            return;
        };
        let t = self.period;
        // Backward sweep: p ← Aᵀp + Yᵀκ.
        let (mut pp, mut pv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in (0..N).rev() {
            let st = &tv.stage[k];
            let mut r = [0.0f64; 6];
            for i in 0..6 {
                r[i] = free[k][i] * x[k][i] - pv[i] * t;
            }
            // S⁻¹ is symmetric: S⁻¹r = (S⁻¹)ᵀr, summed over rows.
            let mut kap = [0.0f64; 6];
            block::tr_mat_vec_add(&mut kap, &self.s_inv[k], &r);
            // Inputs removed at the build and free now: their own diagonal scaling.
            for i in 0..6 {
                kappa[k][i] = kap[i] + tv.released[k][i] * free[k][i] * x[k][i];
            }
            let [y1, y2] = &self.bpa[k];
            let mut npp = [0.0f64; 6];
            block::tr_mat_vec_add(&mut npp, &st.fp, &pp);
            block::tr_mat_vec_add(&mut npp, y1, &kap);
            let mut npv = pv;
            block::tr_mat_vec_add(&mut npv, &st.fv, &pp);
            block::tr_mat_vec_add(&mut npv, y2, &kap);
            if tv.gravity {
                for l in 0..3 {
                    for i in 0..3 {
                        npp[3 + i] += st.ge[l][i] * pv[l];
                        npv[3 + i] += st.gw[l][i] * pv[l];
                    }
                }
            }
            (pp, pv) = (npp, npv);
        }
        // Forward sweep from the zero state: s ← A s + B u.
        let (mut sp, mut sv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in 0..N {
            let st = &tv.stage[k];
            let [g1, g2] = &self.gain_t[k];
            let mut u: [f64; 6] = kappa[k].into();
            block::tr_mat_vec_add(&mut u, g1, &sp);
            block::tr_mat_vec_add(&mut u, g2, &sv);
            for (wa, &slot) in w.iter_mut().zip(tv.schur_slots[..tv.schur_len].iter()) {
                let (ka, ia) = tv.col_idx[slot];
                if ka == k {
                    *wa = u[ia];
                }
            }
            for i in 0..6 {
                x[k][i] = free[k][i] * u[i];
                if tv.released[k][i] != 0.0 {
                    // Not part of the Riccati model: no effect on the states.
                    u[i] = 0.0;
                }
            }
            let fs = block::mat_vec(&st.fp, &sp);
            let fw = block::mat_vec(&st.fv, &sv);
            if tv.gravity {
                // The gravity rows act on v (rows 0..3 of V) through η and ω of this stage.
                let (eta, om) = ([sp[3], sp[4], sp[5]], [sv[3], sv[4], sv[5]]);
                for i in 0..3 {
                    let (ge, gw) = (&st.ge[i], &st.gw[i]);
                    sv[i] += ge[0] * eta[0]
                        + ge[1] * eta[1]
                        + ge[2] * eta[2]
                        + gw[0] * om[0]
                        + gw[1] * om[1]
                        + gw[2] * om[2];
                }
            }
            for i in 0..6 {
                sp[i] = fs[i] + fw[i];
                sv[i] += u[i] * t;
            }
        }
    }

    /// The reference model of [`Self::ensure`]: `x ← free ⊙ H⁻¹ (free ⊙ x)`.
    fn apply_reference(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        kappa: &mut [Vector6<f64>; N],
    ) {
        let t = self.period;
        let c = &self.c_hat;
        // Backward sweep: linear term p = [p_ψ; p_V] of the cost-to-go.
        let (mut pp, mut pv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in (0..N).rev() {
            let (fk, xk): ([f64; 6], [f64; 6]) = (free[k].into(), x[k].into());
            let mut r = [0.0f64; 6];
            for i in 0..6 {
                r[i] = fk[i] * xk[i] - pv[i] * t;
            }
            let mut kap = [0.0f64; 6];
            block::tr_mat_vec_add(&mut kap, &self.s_inv[k], &r);
            kappa[k] = Vector6::from(kap);
            // p ← Aᵀp + Yᵀκ with Aᵀ = [[I, T Cᵀ], [T I, I]], Cᵀp_V = [0; ĉᵀ p_v].
            let mut npp = pp;
            let mut npv = pv;
            block::tr_mat_vec_add(&mut npp, &self.bpa[k][0], &kap);
            block::tr_mat_vec_add(&mut npv, &self.bpa[k][1], &kap);
            for i in 0..6 {
                npv[i] += pp[i] * t;
            }
            for j in 0..3 {
                // (ĉᵀ p_v)_j = Σ_i ĉ_ij p_v,i
                let mut acc = 0.0;
                for i in 0..3 {
                    acc += c[(i, j)] * pv[i];
                }
                npp[3 + j] += acc * t;
            }
            (pp, pv) = (npp, npv);
        }
        // Forward sweep from the zero state.
        let (mut sp, mut sv) = ([0.0f64; 6], [0.0f64; 6]);
        for k in 0..N {
            let mut u: [f64; 6] = kappa[k].into();
            block::tr_mat_vec_add(&mut u, &self.gain_t[k][0], &sp);
            block::tr_mat_vec_add(&mut u, &self.gain_t[k][1], &sv);
            x[k] = free[k].component_mul(&Vector6::from(u));
            // s ← A s + B u.
            let mut ce = [0.0f64; 3];
            for (i, cei) in ce.iter_mut().enumerate() {
                for j in 0..3 {
                    *cei += c[(i, j)] * sp[3 + j];
                }
            }
            for i in 0..6 {
                sp[i] += sv[i] * t;
                sv[i] += u[i] * t;
            }
            for i in 0..3 {
                sv[i] += ce[i] * t;
            }
        }
    }
}
