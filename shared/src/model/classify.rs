//! Classification (section 3.2.3): decide whether a structure, possibly nonplanar and
//! described in any body frame with any rotor numbering, is SCTR or PCTR, and recover its
//! tilt angles, arm radius and the frame in which it takes the canonical form.
//!
//! Method and conventions:
//! - For both classes `Σ_i t_i = 6 cos β cos γ n`, with n the normal of the rotor plane, and
//!   every axis makes the same angle with n (`n · t_i = cos β cos γ > 0`). So the plane
//!   normal is the mean thrust direction; the rotors are slid onto the plane through the
//!   centre of mass along it (Theorem 3.1).
//! - The slid rotors must form a regular hexagon of radius r centred on the centre of mass,
//!   with spins alternating around it.
//! - Rotor 1 of the canonical form is the lowest-numbered rotor spinning `+1`; the plane
//!   frame has z = n, x towards rotor 1, and the numbering runs counter-clockwise about n.
//!   For a genuine SCTR/PCTR the three `+1` rotors are equivalent (three-fold symmetry), so
//!   this choice does not affect the recovered angles.
//! - Each canonical axis `R_z(−θ_k) R_πᵀ t` equals `(sin β_k cos γ_k, −sin γ_k, cos β_k cos γ_k)`;
//!   with β_k, γ_k in (−π/2, π/2) this is inverted uniquely. SCTR needs `β_k = β`,
//!   `γ_k = (−1)^(k−1) γ`; PCTR needs `β_k = (−1)^(k−1) β`, `γ_k = (−1)^(k−1) γ`; β = 0 is
//!   both. With these ranges and conventions (β, γ) are unique, and Okuma's structure yields
//!   `β_P = 2 atan(√(2/3) − √(5/3))`, `γ_P = atan √(1/5)` exactly as in the reference.
//! - The class looks only at the rotor geometry and spins (conditions 1-3 of Definitions
//!   3.2/3.3). Condition 4 (inertia `diag(I_h, I_h, I_v)` in the plane frame) is reported
//!   separately in [`Fit::inertia_symmetric`]; the closed forms of Lemma 3.2 and Appendix A.2
//!   need it.

use core::f64::consts::FRAC_PI_3;

use nalgebra::{Matrix3, Vector3};

use super::{alternating, hexagon_angle, Structure};
use crate::lie::{rot_x, rot_y, rot_z};

/// Default tolerance of [`classify`] (relative for lengths, absolute for unit vectors).
pub const CLASSIFY_TOL: f64 = 1e-9;

/// The class of a hexarotor structure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    /// Symmetric-coplanar-tilted-rotor (Definition 3.2) with β ≠ 0.
    Sctr,
    /// Parallel-coplanar-tilted-rotor (Definition 3.3) with β ≠ 0.
    Pctr,
    /// β = 0: SCTR and PCTR at once.
    Both,
    /// Neither.
    Other,
}

impl Class {
    /// Lower-case name: `"sctr"`, `"pctr"`, `"both"` or `"other"`.
    pub fn name(&self) -> &'static str {
        match self {
            Class::Sctr => "sctr",
            Class::Pctr => "pctr",
            Class::Both => "both",
            Class::Other => "other",
        }
    }
}

/// The canonical form found by [`classify`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Tilt angle β (β_S or β_P), rad.
    pub beta: f64,
    /// Tilt angle γ (γ_S or γ_P), rad.
    pub gamma: f64,
    /// Radius r of the hexagon after sliding the rotors onto the plane, m.
    pub arm: f64,
    /// `R_cπ`: the plane frame's axes (columns) in the body frame. Canonical coordinates are
    /// `R_cπᵀ x`.
    pub plane_rot: Matrix3<f64>,
    /// `order[k]` is the index in the given structure of canonical rotor k (0-based).
    pub order: [usize; 6],
    /// How far each given rotor was slid along its thrust axis to reach the plane, m.
    pub offsets: [f64; 6],
    /// Whether the inertia is `diag(I_h, I_h, I_v)` in the plane frame (condition 4).
    pub inertia_symmetric: bool,
}

/// Result of [`classify`]: the class, and for SCTR / PCTR / both the canonical form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Classification {
    /// The class.
    pub class: Class,
    /// The canonical form; `None` exactly when the class is [`Class::Other`].
    pub fit: Option<Fit>,
}

impl Classification {
    const OTHER: Classification = Classification {
        class: Class::Other,
        fit: None,
    };
}

/// Classifies with the default tolerance [`CLASSIFY_TOL`]; see the module notes.
pub fn classify(s: &Structure) -> Classification {
    classify_with_tolerance(s, CLASSIFY_TOL)
}

/// Canonical unit thrust axis `R_y(β) R_x(γ) e3` of a rotor in its hexagon slot.
fn local_axis(beta: f64, gamma: f64) -> Vector3<f64> {
    (rot_y(beta) * rot_x(gamma)).column(2).into_owned()
}

/// Classifies a structure; `tol` bounds the relative position error and the axis error.
/// Never panics; non-finite data gives [`Class::Other`].
pub fn classify_with_tolerance(s: &Structure, tol: f64) -> Classification {
    let axes: [Vector3<f64>; 6] = core::array::from_fn(|i| s.rotors[i].axis());
    let finite = s
        .rotors
        .iter()
        .zip(axes.iter())
        .all(|(r, t)| r.pos.iter().chain(t.iter()).all(|x| x.is_finite()));
    if !finite || !tol.is_finite() || tol <= 0.0 {
        return Classification::OTHER;
    }
    let sum: Vector3<f64> = axes.iter().sum();
    let len = sum.norm();
    if len < 1e-6 {
        return Classification::OTHER;
    }
    let n = sum / len;

    // Equal incidence n·t_i = cos β cos γ > 0 and the intersections with the plane.
    let c = len / 6.0;
    let mut offsets = [0.0; 6];
    let mut q = [Vector3::zeros(); 6];
    for i in 0..6 {
        let nt = n.dot(&axes[i]);
        if nt <= 1e-6 || (nt - c).abs() > tol {
            return Classification::OTHER;
        }
        offsets[i] = -n.dot(&s.rotors[i].pos) / nt;
        q[i] = s.rotors[i].pos + axes[i] * offsets[i];
    }

    // Regular hexagon, counter-clockwise about n, starting at the first +1 rotor.
    let arm = q.iter().map(|x| x.norm()).sum::<f64>() / 6.0;
    if arm <= 1e-9 {
        return Classification::OTHER;
    }
    let Some(first) = s.rotors.iter().position(|r| r.spin == 1) else {
        return Classification::OTHER;
    };
    let x = q[first] / q[first].norm();
    let y = n.cross(&x);
    let plane_rot = Matrix3::from_columns(&[x, y, n]);
    let mut order = [usize::MAX; 6];
    for (i, qi) in q.iter().enumerate() {
        let l = plane_rot.transpose() * qi / arm;
        let phi = libm::atan2(l.y, l.x);
        let slot = (libm::round(phi / FRAC_PI_3) as i64).rem_euclid(6) as usize;
        let th = hexagon_angle(slot);
        let want = Vector3::new(libm::cos(th), libm::sin(th), 0.0);
        if (l - want).norm() > tol || order[slot] != usize::MAX {
            return Classification::OTHER;
        }
        if f64::from(s.rotors[i].spin) != alternating(slot) {
            return Classification::OTHER;
        }
        order[slot] = i;
    }

    // Canonical axes and their tilt angles.
    let local: [Vector3<f64>; 6] =
        core::array::from_fn(|k| rot_z(-hexagon_angle(k)) * plane_rot.transpose() * axes[order[k]]);
    let angles = |a: &Vector3<f64>| {
        let a = a / a.norm();
        (libm::atan2(a.x, a.z), libm::asin((-a.y).clamp(-1.0, 1.0)))
    };
    let (beta, gamma) = angles(&local[0]);
    let matches = |beta_sign_alternates: bool| {
        (0..6).all(|k| {
            let sign = alternating(k);
            let b = if beta_sign_alternates {
                sign * beta
            } else {
                beta
            };
            (local[k] / local[k].norm() - local_axis(b, sign * gamma)).norm() <= tol
        })
    };
    let is_sctr = matches(false);
    let is_pctr = matches(true);
    let class = match (is_sctr, is_pctr) {
        (true, true) => Class::Both,
        (true, false) => Class::Sctr,
        (false, true) => Class::Pctr,
        (false, false) => return Classification::OTHER,
    };
    let beta = if class == Class::Both { 0.0 } else { beta };

    let ip = plane_rot.transpose() * s.inertia * plane_rot;
    let scale = ip.abs().max();
    let off = ip - Matrix3::from_diagonal(&ip.diagonal());
    let inertia_symmetric = scale > 0.0
        && off.abs().max() <= tol * scale
        && (ip[(0, 0)] - ip[(1, 1)]).abs() <= tol * scale;

    Classification {
        class,
        fit: Some(Fit {
            beta,
            gamma,
            arm,
            plane_rot,
            order,
            offsets,
            inertia_symmetric,
        }),
    }
}
