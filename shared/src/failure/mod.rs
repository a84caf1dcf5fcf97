//! What a structure can still do after losing one rotor: the zero-torque thrusts of the five
//! that remain, the rotors that must stop for the torque to vanish, and the rank of the torque
//! map of those left running (the fail-safe robustness of a tilted hexarotor).
//!
//! With rotor `i` lost, a static hover at some attitude needs thrusts `f` of the other five,
//! within `[f_min, f_max]`, with zero torque `T f = 0` (`T`: the torque rows of `B`). Those `f`
//! form a polytope in the null space of `T`; the largest force `‖F f‖` over it is reached at a
//! vertex, found by enumerating the vertices (every choice of `k` active limits, `k` the null
//! space's dimension). A remaining rotor whose entry vanishes across the whole null space must
//! stop.
//!
//! In flight, [`RotorMonitor`] names a rotor that lost thrust from the observers' estimate of
//! the unmodelled wrench.

mod esc;
mod monitor;

pub use esc::{EscConfig, EscCounters, EscFailure, EscFault, EscMonitor, FAILING_FLAGS};
pub use monitor::{MonitorConfig, MonitorCounters, RotorFault, RotorHealth, RotorMonitor};

use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector3};

use crate::alloc::allocation_matrix;
use crate::model::Structure;

type Mat5 = SMatrix<f64, 5, 5>;

/// Relative size below which an eigenvalue of `TᵀT` (or `TTᵀ`) counts as zero.
const RANK_TOLERANCE: f64 = 1e-10;
/// Tolerance of the limits when checking a vertex, N.
const LIMIT_TOLERANCE: f64 = 1e-9;

/// The vehicle the monitors' tests fly: Table 3.2, SCTR γ = 0.4234.
#[cfg(test)]
mod fixtures {
    use crate::alloc::Allocator;
    use crate::model::{Structure, Vehicle};
    use nalgebra::Vector6;

    pub fn alloc() -> Allocator {
        let v = Vehicle::table_3_2();
        Allocator::new(&Structure::sctr(&v, 0.0, 0.4234).unwrap()).unwrap()
    }

    /// The hover wrench, body frame.
    pub fn hover() -> Vector6<f64> {
        let v = Vehicle::table_3_2();
        Vector6::new(0.0, 0.0, v.mass * v.gravity, 0.0, 0.0, 0.0)
    }
}

/// One rotor lost: what the other five can do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotorLoss {
    /// The lost rotor (0-based).
    pub rotor: usize,
    /// Largest zero-torque force of the remaining rotors within their limits, over the weight
    /// `mG` (0 when only zero thrust gives zero torque).
    pub margin: f64,
    /// The thrusts of that force, N (the lost rotor at 0).
    pub thrusts: [f64; 6],
    /// That force, body frame, N.
    pub force: Vector3<f64>,
    /// The remaining rotors that are at zero for every zero-torque thrust.
    pub must_stop: [bool; 6],
    /// Rank of the torque map of the rotors left running (the remaining ones that need not
    /// stop).
    pub torque_rank: usize,
    /// Dimension of the zero-torque thrusts of the five remaining rotors.
    pub null_dim: usize,
}

impl RotorLoss {
    /// Angle between the force and body z, rad (0 for no force).
    pub fn force_tilt(&self) -> f64 {
        let n = self.force.norm();
        if n > 0.0 {
            libm::acos((self.force.z / n).clamp(-1.0, 1.0))
        } else {
            0.0
        }
    }
}

/// The loss of rotor `lost` (0-based; `None` beyond 5 or for a structure whose weight is not
/// positive and finite).
pub fn rotor_loss(s: &Structure, lost: usize) -> Option<RotorLoss> {
    let weight = s.mass * s.gravity;
    if lost >= 6 || !(weight > 0.0 && weight.is_finite()) {
        return None;
    }
    let b = allocation_matrix(s);
    let rest: [usize; 5] = core::array::from_fn(|j| if j < lost { j } else { j + 1 });
    let t = SMatrix::<f64, 3, 5>::from_fn(|r, c| b[(3 + r, rest[c])]);
    let f = SMatrix::<f64, 3, 5>::from_fn(|r, c| b[(r, rest[c])]);
    // Null space of T from the eigenvectors of TᵀT with (relatively) zero eigenvalues.
    let eig = SymmetricEigen::new(t.transpose() * t);
    let scale = eig.eigenvalues.amax().max(f64::MIN_POSITIVE);
    let mut basis = [[0.0f64; 5]; 5];
    let mut k = 0;
    for (i, lambda) in eig.eigenvalues.iter().enumerate() {
        if *lambda <= RANK_TOLERANCE * scale {
            for (r, row) in basis.iter_mut().enumerate() {
                row[k] = eig.eigenvectors[(r, i)];
            }
            k += 1;
        }
    }
    let lo: [f64; 5] = rest.map(|j| s.f_min[j]);
    let hi: [f64; 5] = rest.map(|j| s.f_max[j]);
    let mut must_stop = [false; 6];
    for (r, &j) in rest.iter().enumerate() {
        let norm2: f64 = basis[r][..k].iter().map(|x| x * x).sum();
        must_stop[j] = norm2 <= 1e-18;
    }
    let (best, best_norm) = largest_zero_torque_force(&basis, k, &lo, &hi, &f);
    let mut thrusts = [0.0; 6];
    for (r, &j) in rest.iter().enumerate() {
        thrusts[j] = best[r];
    }
    let force = f * nalgebra::Vector5::from(best);
    // Torque rank of the rotors left running.
    let mut ttt = Matrix3::zeros();
    for (c, &j) in rest.iter().enumerate() {
        if !must_stop[j] {
            let col = t.column(c);
            ttt += col * col.transpose();
        }
    }
    let ev = SymmetricEigen::new(ttt).eigenvalues;
    let tscale = ev.amax();
    let torque_rank = if tscale > 0.0 {
        ev.iter().filter(|l| **l > RANK_TOLERANCE * tscale).count()
    } else {
        0
    };
    Some(RotorLoss {
        rotor: lost,
        margin: best_norm / weight,
        thrusts,
        force,
        must_stop,
        torque_rank,
        null_dim: k,
    })
}

/// Every single-rotor loss of `s`, rotor 0 to 5.
pub fn rotor_losses(s: &Structure) -> Option<[RotorLoss; 6]> {
    let mut out = [rotor_loss(s, 0)?; 6];
    for (i, o) in out.iter_mut().enumerate().skip(1) {
        *o = rotor_loss(s, i)?;
    }
    Some(out)
}

/// The vertex of `{f = Z c : lo ≤ f ≤ hi}` (`Z`: the first `k` columns of `basis`) with the
/// largest `‖F f‖`, and that norm; the zero vector when no vertex is feasible.
fn largest_zero_torque_force(
    basis: &[[f64; 5]; 5],
    k: usize,
    lo: &[f64; 5],
    hi: &[f64; 5],
    force: &SMatrix<f64, 3, 5>,
) -> ([f64; 5], f64) {
    let mut best = [0.0f64; 5];
    let mut best_norm = 0.0f64;
    let feasible = |f: &[f64; 5]| {
        (0..5).all(|j| f[j] >= lo[j] - LIMIT_TOLERANCE && f[j] <= hi[j] + LIMIT_TOLERANCE)
    };
    if k == 0 {
        return (best, best_norm);
    }
    // Constraint `c` in 0..10: rotor `c % 5` at its lower (c < 5) or upper limit.
    for mask in 0u32..(1 << 10) {
        if mask.count_ones() as usize != k || (mask & (mask >> 5) & 0x1f) != 0 {
            continue;
        }
        let mut a = Mat5::zeros();
        let mut rhs = [0.0f64; 5];
        let mut row = 0;
        for c in 0..10 {
            if mask & (1 << c) == 0 {
                continue;
            }
            let j = c % 5;
            for col in 0..k {
                a[(row, col)] = basis[j][col];
            }
            rhs[row] = if c < 5 { lo[j] } else { hi[j] };
            row += 1;
        }
        let Some(coef) = solve(&a, &rhs, k) else {
            continue;
        };
        let f: [f64; 5] = core::array::from_fn(|j| (0..k).map(|c| basis[j][c] * coef[c]).sum());
        if !feasible(&f) {
            continue;
        }
        let n = (force * nalgebra::Vector5::from(f)).norm();
        if n > best_norm {
            best_norm = n;
            best = f;
        }
    }
    (best, best_norm)
}

/// The solution of the leading `k × k` block of `a` against `rhs` (Gaussian elimination with
/// partial pivoting); `None` when it is (numerically) singular.
fn solve(a: &Mat5, rhs: &[f64; 5], k: usize) -> Option<[f64; 5]> {
    let mut m = *a;
    let mut b = *rhs;
    let scale = m.amax().max(f64::MIN_POSITIVE);
    for col in 0..k {
        let (p, pv) = (col..k)
            .map(|r| (r, libm::fabs(m[(r, col)])))
            .fold((col, -1.0), |acc, x| if x.1 > acc.1 { x } else { acc });
        if pv <= 1e-12 * scale {
            return None;
        }
        m.swap_rows(col, p);
        b.swap(col, p);
        for r in col + 1..k {
            let factor = m[(r, col)] / m[(col, col)];
            for c in col..k {
                m[(r, c)] -= factor * m[(col, c)];
            }
            b[r] -= factor * b[col];
        }
    }
    let mut x = [0.0f64; 5];
    for r in (0..k).rev() {
        let mut v = b[r];
        for c in r + 1..k {
            v -= m[(r, c)] * x[c];
        }
        x[r] = v / m[(r, r)];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Vehicle;
    use nalgebra::Vector6;
    use proptest::prelude::*;

    /// The opposite rotor must stop, the rest keep a rank-2 torque map, and the margin is
    /// the same for every rotor (the structures are symmetric).
    fn check(s: &Structure, margin: f64) -> [RotorLoss; 6] {
        let l = rotor_losses(s).unwrap();
        let b = allocation_matrix(s);
        for x in &l {
            assert!(
                (x.margin - margin).abs() < 5e-4,
                "rotor {}: {}",
                x.rotor + 1,
                x.margin
            );
            let mut stop = [false; 6];
            stop[(x.rotor + 3) % 6] = true;
            assert_eq!(x.must_stop, stop, "rotor {}", x.rotor + 1);
            assert_eq!((x.torque_rank, x.null_dim), (2, 2));
            // The optimum: within the limits, zero torque, the lost and the stopped rotors off.
            let w = b * Vector6::from(x.thrusts);
            assert!(w.fixed_rows::<3>(3).norm() < 1e-9, "{w}");
            assert!((w.fixed_rows::<3>(0) - x.force).norm() < 1e-9);
            assert_eq!(x.thrusts[x.rotor], 0.0);
            assert!(x.thrusts[(x.rotor + 3) % 6].abs() < 1e-9);
            for j in 0..6 {
                assert!(x.thrusts[j] >= s.f_min[j] - 1e-9 && x.thrusts[j] <= s.f_max[j] + 1e-9);
            }
        }
        l
    }

    #[test]
    fn one_rotor_lost_leaves_four_with_a_tilted_hover() {
        let v = Vehicle::table_3_2();
        // The default vehicle: 1.82 × the weight with all four at f_max, 12.7° from body z.
        let l = check(&Structure::sctr(&v, 0.0, 0.4234).unwrap(), 1.8164);
        for x in &l {
            assert!((x.force_tilt().to_degrees() - 12.70).abs() < 0.01);
            for j in 0..6 {
                if j != x.rotor && j != (x.rotor + 3) % 6 {
                    assert!((x.thrusts[j] - v.f_max).abs() < 1e-9);
                }
            }
        }
        check(&Structure::sctr(&v, 0.0, 0.8148).unwrap(), 1.5092);
        check(&Structure::okuma(&v).unwrap(), 1.3744);
        // The PCTR transport optimum of section 5.3, (β, γ) = (0.1813, 0.0560).
        check(&Structure::pctr(&v, 0.1813, 0.0560).unwrap(), 1.9176);
    }

    #[test]
    fn a_parallel_hexarotor_keeps_zero_torque_thrusts_with_every_rotor() {
        // Untilted rotors: the torque rows of five rotors still have rank 3, and the force is
        // vertical.
        let v = Vehicle::table_3_2();
        let l = rotor_losses(&Structure::sctr(&v, 0.0, 0.0).unwrap()).unwrap();
        for x in &l {
            assert_eq!(x.null_dim, 2);
            assert!(x.force_tilt() < 1e-9);
        }
    }

    #[test]
    fn out_of_range_rotor_is_refused() {
        let v = Vehicle::table_3_2();
        assert!(rotor_loss(&Structure::sctr(&v, 0.0, 0.4234).unwrap(), 6).is_none());
    }

    proptest! {
        /// No zero-torque thrust of the remaining rotors within the limits gives more force
        /// than the margin: random points of the null space, scaled into the box.
        #[test]
        fn no_feasible_zero_torque_thrust_beats_the_margin(
            lost in 0usize..6, c in proptest::array::uniform2(-1.0f64..1.0),
            gamma in 0.1f64..0.9, pctr in proptest::bool::ANY) {
            let v = Vehicle::table_3_2();
            let s = if pctr {
                Structure::pctr(&v, gamma, 0.1).unwrap()
            } else {
                Structure::sctr(&v, 0.0, gamma).unwrap()
            };
            let l = rotor_loss(&s, lost).unwrap();
            let b = allocation_matrix(&s);
            let rest: [usize; 5] = core::array::from_fn(|j| if j < lost { j } else { j + 1 });
            let t = SMatrix::<f64, 3, 5>::from_fn(|r, k| b[(3 + r, rest[k])]);
            let eig = SymmetricEigen::new(t.transpose() * t);
            let mut idx: [usize; 5] = core::array::from_fn(|i| i);
            idx.sort_by(|a, b| eig.eigenvalues[*a].total_cmp(&eig.eigenvalues[*b]));
            let z = eig.eigenvectors.column(idx[0]) * c[0] + eig.eigenvectors.column(idx[1]) * c[1];
            // Scale the direction to the largest multiple inside [0, f_max] (if any).
            let mut scale = f64::INFINITY;
            for j in 0..5 {
                if z[j] > 1e-12 {
                    scale = scale.min(v.f_max / z[j]);
                } else if z[j] < -1e-12 {
                    scale = 0.0;
                }
            }
            if scale.is_finite() && scale > 0.0 {
                let f = z * scale;
                let force = SMatrix::<f64, 3, 5>::from_fn(|r, k| b[(r, rest[k])]) * f;
                prop_assert!(force.norm() / (s.mass * s.gravity) <= l.margin + 1e-9);
            }
        }
    }
}
