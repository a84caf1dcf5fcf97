//! Six-vectors `[linear; angular]` (twists, wrenches, Cayley parameters `[ξ; η]`): their halves.

use nalgebra::{Vector3, Vector6};

/// The linear (first) half.
#[inline]
pub fn linear(x: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(x[0], x[1], x[2])
}

/// The angular (second) half.
#[inline]
pub fn angular(x: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(x[3], x[4], x[5])
}

/// Both halves.
#[inline]
pub fn split(x: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (linear(x), angular(x))
}

/// `[a; b]`.
#[inline]
pub fn join(a: &Vector3<f64>, b: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

/// `[a; 0]`.
#[inline]
pub fn linear_only(a: &Vector3<f64>) -> Vector6<f64> {
    join(a, &Vector3::zeros())
}

/// Whether every entry is finite.
#[inline]
pub fn finite(x: &Vector6<f64>) -> bool {
    x.iter().all(|c| c.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halves_round_trip() {
        let x = Vector6::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0);
        let (a, b) = split(&x);
        assert_eq!(join(&a, &b), x);
        assert_eq!(linear(&x), a);
        assert_eq!(angular(&x), b);
        assert_eq!(linear_only(&a), Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0));
        assert!(finite(&x));
        assert!(!finite(&Vector6::new(0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0)));
    }
}
