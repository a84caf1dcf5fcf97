//! Kinematic limits of a trajectory: the peak of every component of velocity, acceleration,
//! angular velocity and angular acceleration against a bound, and the uniform time stretch
//! that brings the peaks within the bounds.
//!
//! Each limit bounds the magnitude of every component on its own (world x, y, z for the linear
//! quantities, body x, y, z for the angular ones), not the norm. The peaks are found per
//! segment on a grid of [`GRID`] intervals, refined by golden-section search around the largest
//! grid value of every component; the knot values are on the grid.
//!
//! Stretching time by `k ≥ 1` about the first waypoint (`t ↦ t_0 + k (t − t_0)`) rebuilds the
//! same curves at `1/k` the pace (the interpolants are invariant under it): velocities and
//! angular velocities scale by `1/k`, accelerations by `1/k²`. The least feasible `k` is thus
//! the largest of `v̂/v_max`, `√(â/a_max)`, `ω̂/ω_max`, `√(α̂/α_max)` and 1.

use core::fmt;

use super::{Sample, Trajectory, Waypoint};

/// Grid intervals per segment for the peak search.
const GRID: usize = 32;

/// Golden-section iterations refining a peak (bracket shrinks by `0.618` each).
const REFINE: usize = 48;

/// Relative margins tried in turn above the computed least stretch, so that rounding in the
/// rebuilt trajectory does not leave a peak a hair beyond its limit.
const STRETCH_MARGINS: [f64; 3] = [1e-9, 1e-6, 1e-3];

/// Bounds on the magnitude of each component. `f64::INFINITY` leaves a quantity unbounded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Velocity, each world-frame component (m/s).
    pub max_speed_m_s: f64,
    /// Acceleration, each world-frame component (m/s²).
    pub max_accel_m_s2: f64,
    /// Angular velocity, each body-frame component (rad/s).
    pub max_rate_rad_s: f64,
    /// Angular acceleration, each body-frame component (rad/s²).
    pub max_angular_accel_rad_s2: f64,
}

impl Limits {
    /// Every quantity unbounded.
    pub const NONE: Limits = Limits {
        max_speed_m_s: f64::INFINITY,
        max_accel_m_s2: f64::INFINITY,
        max_rate_rad_s: f64::INFINITY,
        max_angular_accel_rad_s2: f64::INFINITY,
    };

    fn get(&self, q: Quantity) -> f64 {
        match q {
            Quantity::Velocity => self.max_speed_m_s,
            Quantity::Acceleration => self.max_accel_m_s2,
            Quantity::Rate => self.max_rate_rad_s,
            Quantity::AngularAccel => self.max_angular_accel_rad_s2,
        }
    }
}

/// A limited quantity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// Velocity, world frame (m/s).
    Velocity,
    /// Acceleration, world frame (m/s²).
    Acceleration,
    /// Angular velocity, body frame (rad/s).
    Rate,
    /// Angular acceleration, body frame (rad/s²).
    AngularAccel,
}

impl Quantity {
    const ALL: [Quantity; 4] = [
        Quantity::Velocity,
        Quantity::Acceleration,
        Quantity::Rate,
        Quantity::AngularAccel,
    ];

    /// Its name, e.g. `"acceleration"`.
    pub fn name(self) -> &'static str {
        match self {
            Quantity::Velocity => "velocity",
            Quantity::Acceleration => "acceleration",
            Quantity::Rate => "angular velocity",
            Quantity::AngularAccel => "angular acceleration",
        }
    }

    /// Its unit, e.g. `"m/s²"`.
    pub fn unit(self) -> &'static str {
        match self {
            Quantity::Velocity => "m/s",
            Quantity::Acceleration => "m/s²",
            Quantity::Rate => "rad/s",
            Quantity::AngularAccel => "rad/s²",
        }
    }

    /// Whether it scales with the square of the pace (accelerations) rather than the pace.
    fn second_order(self) -> bool {
        matches!(self, Quantity::Acceleration | Quantity::AngularAccel)
    }

    fn of(self, s: &Sample) -> &nalgebra::Vector3<f64> {
        match self {
            Quantity::Velocity => &s.velocity_m_s,
            Quantity::Acceleration => &s.accel_m_s2,
            Quantity::Rate => &s.omega_rad_s,
            Quantity::AngularAccel => &s.alpha_rad_s2,
        }
    }
}

/// A component axis: world axes for velocity and acceleration, body axes for the angular
/// quantities.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    const ALL: [Axis; 3] = [Axis::X, Axis::Y, Axis::Z];

    /// `"x"`, `"y"` or `"z"`.
    pub fn name(self) -> &'static str {
        match self {
            Axis::X => "x",
            Axis::Y => "y",
            Axis::Z => "z",
        }
    }
}

/// A component beyond its limit, at its peak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// Time of the peak (s).
    pub t_s: f64,
    /// The quantity and its component.
    pub quantity: Quantity,
    pub axis: Axis,
    /// The component's value there (signed; unit of the quantity).
    pub value: f64,
    /// The bound on its magnitude.
    pub limit: f64,
}

impl fmt::Display for LimitViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let u = self.quantity.unit();
        write!(
            f,
            "{} {} reaches {} {u} at t = {} s, limit {} {u}",
            self.quantity.name(),
            self.axis.name(),
            self.value,
            self.t_s,
            self.limit
        )
    }
}

/// Why a limit check or a time stretch failed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LimitError {
    /// A limit is NaN or negative.
    InvalidLimit(Quantity),
    /// The trajectory exceeds a limit; the violation with the largest ratio of value to limit.
    Exceeded(LimitViolation),
    /// No finite stretch meets the limit of this quantity (a zero limit on a quantity that is
    /// not zero throughout, or a stretch so large that the times overflow).
    Unreachable(Quantity),
}

impl fmt::Display for LimitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LimitError::InvalidLimit(q) => write!(f, "{} limit NaN or negative", q.name()),
            LimitError::Exceeded(v) => v.fmt(f),
            LimitError::Unreachable(q) => {
                write!(f, "no finite time stretch meets the {} limit", q.name())
            }
        }
    }
}

/// The largest-magnitude value of one quantity's components.
#[derive(Debug, Clone, Copy)]
struct Peak {
    t_s: f64,
    axis: Axis,
    value: f64,
}

impl<const K: usize> Trajectory<K> {
    /// The peak of every quantity, in the order of [`Quantity::ALL`].
    fn peaks(&self) -> [Peak; 4] {
        let mut best = [Peak {
            t_s: self.start_s(),
            axis: Axis::X,
            value: 0.0,
        }; 4];
        let mut grid = [Sample::at_rest(0.0, crate::lie::Se3::identity()); GRID + 1];
        for i in 0..self.n - 1 {
            let h = self.seg_len(i);
            for (k, g) in grid.iter_mut().enumerate() {
                *g = self.eval(i, h * (k as f64 / GRID as f64));
            }
            for (qi, q) in Quantity::ALL.into_iter().enumerate() {
                for (ai, axis) in Axis::ALL.into_iter().enumerate() {
                    let comp = |s: &Sample| q.of(s)[ai];
                    let (kb, gb) = grid.iter().enumerate().map(|(k, s)| (k, comp(s))).fold(
                        (0, 0.0_f64),
                        |m, c| if c.1.abs() > m.1.abs() { c } else { m },
                    );
                    if gb.abs() < 0.5 * best[qi].value.abs() || gb == 0.0 {
                        continue;
                    }
                    // Golden-section search for the largest |component| around grid point kb.
                    let step = h / GRID as f64;
                    let mut lo = if kb == 0 { 0.0 } else { (kb - 1) as f64 * step };
                    let mut hi = if kb == GRID {
                        h
                    } else {
                        (kb + 1) as f64 * step
                    };
                    let f = |tau: f64| comp(&self.eval(i, tau)).abs();
                    const G: f64 = 0.618_033_988_749_894_9;
                    let mut x1 = hi - G * (hi - lo);
                    let mut x2 = lo + G * (hi - lo);
                    let (mut f1, mut f2) = (f(x1), f(x2));
                    for _ in 0..REFINE {
                        if f1 < f2 {
                            lo = x1;
                            x1 = x2;
                            f1 = f2;
                            x2 = lo + G * (hi - lo);
                            f2 = f(x2);
                        } else {
                            hi = x2;
                            x2 = x1;
                            f2 = f1;
                            x1 = hi - G * (hi - lo);
                            f1 = f(x1);
                        }
                    }
                    let (mut tb, mut vb) = (kb as f64 * step, gb);
                    let xm = if f1 > f2 { x1 } else { x2 };
                    let vm = comp(&self.eval(i, xm));
                    if vm.abs() > vb.abs() {
                        (tb, vb) = (xm, vm);
                    }
                    if vb.abs() > best[qi].value.abs() {
                        best[qi] = Peak {
                            t_s: self.wps[i].t_s + tb,
                            axis,
                            value: vb,
                        };
                    }
                }
            }
        }
        best
    }

    /// Checks every component of velocity, acceleration (world frame), angular velocity and
    /// angular acceleration (body frame) against `limits` over the whole trajectory.
    ///
    /// Errors: [`LimitError::InvalidLimit`] for a NaN or negative limit;
    /// [`LimitError::Exceeded`] with the worst violation (largest ratio of value to limit):
    /// its time, quantity, axis, value and limit.
    pub fn check(&self, limits: &Limits) -> Result<(), LimitError> {
        validate(limits)?;
        let peaks = self.peaks();
        let mut worst: Option<(f64, LimitViolation)> = None;
        for (q, pk) in Quantity::ALL.into_iter().zip(peaks) {
            let limit = limits.get(q);
            let ratio = ratio(pk.value, limit);
            if ratio > 1.0 && worst.is_none_or(|(r, _)| ratio > r) {
                worst = Some((
                    ratio,
                    LimitViolation {
                        t_s: pk.t_s,
                        quantity: q,
                        axis: pk.axis,
                        value: pk.value,
                        limit,
                    },
                ));
            }
        }
        match worst {
            Some((_, v)) => Err(LimitError::Exceeded(v)),
            None => Ok(()),
        }
    }

    /// The least uniform stretch of time (factor `k ≥ 1`, about the first waypoint) that
    /// brings the trajectory within `limits`, and that factor. Returns a copy and `k = 1` if it
    /// already is within them.
    ///
    /// Errors: [`LimitError::InvalidLimit`] for a NaN or negative limit;
    /// [`LimitError::Unreachable`] if no finite stretch does it; [`LimitError::Exceeded`] if
    /// rounding in the stretched trajectory still leaves a peak beyond a limit.
    pub fn time_scaled(&self, limits: &Limits) -> Result<(Self, f64), LimitError> {
        validate(limits)?;
        let peaks = self.peaks();
        let mut k = 1.0_f64;
        let mut deciding = Quantity::Velocity;
        for (q, pk) in Quantity::ALL.into_iter().zip(peaks) {
            let r = ratio(pk.value, limits.get(q));
            if r == f64::INFINITY {
                return Err(LimitError::Unreachable(q));
            }
            let kq = if q.second_order() { libm::sqrt(r) } else { r };
            if kq > k {
                k = kq;
                deciding = q;
            }
        }
        if k <= 1.0 {
            return Ok((self.clone(), 1.0));
        }
        let mut last = LimitError::Unreachable(deciding);
        for m in STRETCH_MARGINS {
            let km = k * (1.0 + m);
            let t0 = self.start_s();
            let mut wps = [Waypoint::ORIGIN; K];
            for (w, src) in wps.iter_mut().zip(self.waypoints()) {
                *w = Waypoint {
                    t_s: t0 + km * (src.t_s - t0),
                    ..*src
                };
            }
            let Ok(tr) = Self::new(&wps[..self.n]) else {
                return Err(LimitError::Unreachable(deciding));
            };
            match tr.check(limits) {
                Ok(()) => return Ok((tr, km)),
                Err(e) => last = e,
            }
        }
        Err(last)
    }
}

fn validate(limits: &Limits) -> Result<(), LimitError> {
    for q in Quantity::ALL {
        let l = limits.get(q);
        if l.is_nan() || l < 0.0 {
            return Err(LimitError::InvalidLimit(q));
        }
    }
    Ok(())
}

/// `|value| / limit`, with `0/0 = 0` and `x/0 = ∞` for `x ≠ 0`.
fn ratio(value: f64, limit: f64) -> f64 {
    let v = value.abs();
    if v == 0.0 {
        0.0
    } else {
        v / limit
    }
}
