//! Planarization (Theorem 3.1, Lemma 3.1, Corollary 3.1): every rotor may slide along its own
//! thrust axis without changing the wrench map, so any layout is equivalent to a planar one
//! whose rotors lie on a plane through the centre of mass.

use nalgebra::Vector3;

use super::Structure;

/// Why a structure could not be planarized onto the requested plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlanarizeError {
    /// The normal is zero or not finite.
    BadNormal,
    /// A rotor position or axis is not finite.
    NonFinite,
    /// The thrust axis of this rotor (0-based) is parallel to the plane, so its line never
    /// meets it (or meets it too far away to be meaningful).
    ParallelToPlane {
        /// 0-based rotor index.
        rotor: usize,
    },
}

/// A planar equivalent of a structure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Planarized {
    /// The structure with every rotor on the plane `normal · p = 0`.
    pub structure: Structure,
    /// Unit normal of the plane, body frame.
    pub normal: Vector3<f64>,
    /// How far each rotor moved along its thrust axis, m (`p' = p + c R e3`).
    pub offsets: [f64; 6],
}

/// Smallest accepted `|n · t_i|` when sliding onto a plane (about 0.06° from parallel).
const MIN_INCIDENCE: f64 = 1e-3;

/// A plane normal not perpendicular to any thrust axis (Lemma 3.1): the best, in the sense of
/// the largest `min_i |n · t_i|`, among the mean thrust direction, the body axes and thirteen
/// directions on the moment curve `(1, k, k²)`, `k = −6..6`. Any three of the latter are
/// linearly independent, so each of the six great circles `n ⟂ t_i` holds at most two of them
/// and at least one candidate always meets every axis. `None` only for non-finite axes.
pub fn best_plane_normal(s: &Structure) -> Option<Vector3<f64>> {
    let axes: [Vector3<f64>; 6] = core::array::from_fn(|i| s.rotors[i].axis());
    if !axes.iter().all(|a| a.iter().all(|x| x.is_finite())) {
        return None;
    }
    let score = |n: &Vector3<f64>| {
        axes.iter()
            .map(|a| (n.dot(a) / a.norm()).abs())
            .fold(f64::INFINITY, f64::min)
    };
    let mut best: Option<(f64, Vector3<f64>)> = None;
    let mut consider = |n: Vector3<f64>| {
        let norm = n.norm();
        if norm > 1e-12 {
            let n = n / norm;
            let sc = score(&n);
            if best.is_none_or(|(b, _)| sc > b) {
                best = Some((sc, n));
            }
        }
    };
    consider(axes.iter().sum());
    consider(Vector3::z());
    consider(Vector3::x());
    consider(Vector3::y());
    for k in -6..=6 {
        let k = k as f64;
        consider(Vector3::new(1.0, k, k * k));
    }
    best.map(|(_, n)| n)
}

/// Slides every rotor along its thrust axis onto the plane through the centre of mass with
/// the normal chosen by [`best_plane_normal`]. The allocation matrix is unchanged.
pub fn planarize(s: &Structure) -> Result<Planarized, PlanarizeError> {
    let n = best_plane_normal(s).ok_or(PlanarizeError::NonFinite)?;
    planarize_onto(s, &n)
}

/// Slides every rotor along its thrust axis onto the plane `normal · p = 0`:
/// `p' = p − (n·p)/(n·t) t` (Theorem 3.1 with `c = −(n·p)/(n·t)`).
pub fn planarize_onto(s: &Structure, normal: &Vector3<f64>) -> Result<Planarized, PlanarizeError> {
    let len = normal.norm();
    if !len.is_finite() || len <= f64::MIN_POSITIVE {
        return Err(PlanarizeError::BadNormal);
    }
    let n = normal / len;
    let mut offsets = [0.0; 6];
    for (i, r) in s.rotors.iter().enumerate() {
        let t = r.axis();
        if !(r.pos.iter().chain(t.iter()).all(|x| x.is_finite())) {
            return Err(PlanarizeError::NonFinite);
        }
        let nt = n.dot(&t);
        if nt.abs() < MIN_INCIDENCE * t.norm() {
            return Err(PlanarizeError::ParallelToPlane { rotor: i });
        }
        offsets[i] = -n.dot(&r.pos) / nt;
    }
    Ok(Planarized {
        structure: s.slid(&offsets),
        normal: n,
        offsets,
    })
}
