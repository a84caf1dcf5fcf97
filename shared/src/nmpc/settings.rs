//! Solver settings and the named presets of them that are flown and compared.

use core::fmt;
use core::str::FromStr;

use super::lbfgs::RunSettings;
use super::solver::GradientMethod;
use super::NmpcError;

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Stop when `‖x − P(x − ∇J)‖_∞` is at most this.
    pub tolerance: f64,
    /// Iteration cap.
    pub max_iterations: u32,
    /// Armijo constant of the sufficient-decrease test.
    pub armijo: f64,
    /// Maximum backtracking steps per line search.
    pub max_backtracks: u32,
    /// Keep the curvature pairs from the previous solve, shifted by one stage with the warm
    /// start, instead of starting from a scaled identity.
    pub reuse_pairs: bool,
    /// Use the Riccati preconditioner of the problem linearised at the reference as the initial
    /// inverse Hessian (else a diagonal estimate).
    pub lq_preconditioner: bool,
    /// With [`Self::lq_preconditioner`]: at the first iteration of a solve, rebuild the Riccati
    /// preconditioner along the warm start with the exact stage Hessians (a Newton model
    /// reduced to the free inputs; Gauss–Newton where that is not positive definite, the
    /// reference linearisation where neither is usable). A rebuild per solve that iterates:
    /// iterations drop to 1–3 in the transient of 5B (quadratic convergence) at the price of
    /// the rebuild (about 0.4 M instructions at N = 20). The model follows the free set: inputs
    /// that turn active are removed exactly (Schur-complement update), one that leaves its
    /// bound triggers one more rebuild, and warm-started solves release inputs only once the
    /// free ones are nearly optimal. Off by default.
    pub relinearize: bool,
    /// With [`Self::relinearize`]: the number of solves one rebuild is spread over, at least 1
    /// (1: a rebuild at the start of every solve; 0 is refused). With `k > 1` the model is built in the
    /// background, `⌈N/k⌉` stages at the end of each solve, along the solution of the solve
    /// that started the build (looked ahead to the horizon of the solve that completes it), and
    /// replaces the model in use when complete, every `k` solves: it lags the warm start by up
    /// to `2k − 1` periods. No solve after the first pays a whole rebuild: a cold start or a new
    /// problem rebuilds at the start of the solve and builds along its solution at its end.
    /// Problems on which an input can move onto or off a bound
    /// ([`Problem::has_movable_bounds`](super::Problem::has_movable_bounds)) rebuild at every
    /// solve instead, unless [`Self::spread_bounded`]: there the lagging model costs extra
    /// iterations whenever the active set moves, so the spread build lowers the mean but not the
    /// worst period, and the work per period varies 3–7× instead of at most 3×.
    pub relinearize_spread: u32,
    /// With [`Self::relinearize_spread`] `k > 1`: spread the build on problems with movable
    /// bounds as well. When the free set differs from the model's (bounds turning active or
    /// inactive), the model's stages are moved along with the horizon and its Riccati recursion
    /// is run again for the free set (once per solve); an input that leaves its bound later in
    /// the solve gets its diagonal scaling instead of a second rebuild. Off by default.
    pub spread_bounded: bool,
}

/// The solves a rebuild is spread over in the spread Newton configuration
/// ([`Settings::relinearize_spread`]) of `ground` and the firmware. On Simulation 5B four gave a
/// lower mean at N = 20, T = 50 ms (205k instructions per period against 229k) but a worst
/// period 3.04× the median at N = 40 against 2.96× (`scripts/callgrind-nmpc.sh`).
pub const SPREAD_SOLVES: u32 = 3;

impl Default for Settings {
    fn default() -> Self {
        Settings {
            tolerance: 1e-6,
            max_iterations: 200,
            armijo: 1e-4,
            max_backtracks: 30,
            reuse_pairs: false,
            lq_preconditioner: true,
            relinearize: false,
            relinearize_spread: 1,
            spread_bounded: false,
        }
    }
}

impl Settings {
    /// The L-BFGS settings of a run, staying on a face first when `face_first`.
    pub(crate) fn lbfgs(&self, face_first: bool) -> RunSettings {
        RunSettings {
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
            armijo: self.armijo,
            max_backtracks: self.max_backtracks,
            reuse_pairs: self.reuse_pairs,
            face_first,
        }
    }

    /// Refuse the flag combinations that mean nothing ([`NmpcError::InvalidSettings`]):
    /// relinearisation without the Riccati preconditioner, a spread of 0, a spread over more
    /// than one solve without relinearisation, and [`Self::spread_bounded`] without a spread.
    pub fn check(&self) -> Result<(), NmpcError> {
        let spread = self.relinearize_spread > 1;
        let meaningless = (self.relinearize && !self.lq_preconditioner)
            || self.relinearize_spread == 0
            || (spread && !self.relinearize)
            || (self.spread_bounded && !spread);
        if meaningless {
            Err(NmpcError::InvalidSettings)
        } else {
            Ok(())
        }
    }
}

/// The solver presets: the combinations of [`Settings`] that are flown and compared (the
/// firmware's `controller.solver`, `ground nmpc closed-loop --solver`, `ground bench nmpc
/// --config`). All reach the same optimum to the tolerance; they differ in the work per period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(
    feature = "config",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)
)]
#[cfg_attr(feature = "config", serde(rename_all = "kebab-case"))]
pub enum Preset {
    /// Adjoint gradient, projected L-BFGS preconditioned by the Riccati recursion of the
    /// problem linearised at the reference: the lowest mean work, a worst period up to tens of
    /// times the median on bounded transients. Also read as `lbfgs`, its former name.
    #[default]
    #[cfg_attr(feature = "config", serde(alias = "lbfgs"))]
    Flight,
    /// The seed's method: forward-sensitivity gradient (5.16), projected L-BFGS with a scaled
    /// diagonal initial Hessian (no Riccati preconditioner). A ground reference, not flown.
    SeedFaithful,
    /// The flight preset with the preconditioner relinearised at every solve's warm start
    /// (exact stage Hessians, active inputs removed): a few iterations in every period, the
    /// worst period at most about 3× the median, at a higher median.
    Newton,
    /// As [`Preset::Newton`], each rebuild spread over [`SPREAD_SOLVES`] solves in the
    /// background where no input has a movable bound (with bounds it rebuilds at every solve).
    NewtonSpread,
}

impl Preset {
    /// Every preset, in the order of the tables.
    pub const ALL: [Preset; 4] = [
        Preset::Flight,
        Preset::SeedFaithful,
        Preset::Newton,
        Preset::NewtonSpread,
    ];

    /// The stable name (configuration files, command lines, JSON).
    pub const fn name(self) -> &'static str {
        match self {
            Preset::Flight => "flight",
            Preset::SeedFaithful => "seed-faithful",
            Preset::Newton => "newton",
            Preset::NewtonSpread => "newton-spread",
        }
    }

    /// The settings of the preset, with the default stopping rule and iteration cap.
    pub fn settings(self) -> Settings {
        let d = Settings::default();
        match self {
            Preset::Flight => d,
            Preset::SeedFaithful => Settings {
                lq_preconditioner: false,
                ..d
            },
            Preset::Newton => Settings {
                relinearize: true,
                ..d
            },
            Preset::NewtonSpread => Settings {
                relinearize: true,
                relinearize_spread: SPREAD_SOLVES,
                ..d
            },
        }
    }

    /// The gradient the preset uses.
    pub const fn gradient(self) -> GradientMethod {
        match self {
            Preset::SeedFaithful => GradientMethod::ForwardSensitivity,
            _ => GradientMethod::Adjoint,
        }
    }

    /// Whether the preset rebuilds the model along the iterate, i.e. needs a
    /// [`NewtonWorkspace`](super::NewtonWorkspace).
    pub const fn relinearizes(self) -> bool {
        matches!(self, Preset::Newton | Preset::NewtonSpread)
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not a [`Preset`]'s.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownPreset;

impl fmt::Display for UnknownPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(
            "unknown solver preset (expected flight, seed-faithful, newton or newton-spread)",
        )
    }
}

impl FromStr for Preset {
    type Err = UnknownPreset;

    /// A preset by its [`Preset::name`]; `lbfgs` (the former name of the flight preset) is
    /// read as [`Preset::Flight`].
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "lbfgs" {
            return Ok(Preset::Flight);
        }
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or(UnknownPreset)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_settings_are_valid() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>(), Ok(p));
            assert_eq!(p.settings().check(), Ok(()));
        }
        assert_eq!("lbfgs".parse::<Preset>(), Ok(Preset::Flight));
        assert_eq!("newton_spread".parse::<Preset>(), Err(UnknownPreset));
        assert_eq!(Preset::default().settings(), Settings::default());
    }

    #[test]
    fn meaningless_flags_are_refused() {
        let d = Settings::default();
        for s in [
            Settings {
                relinearize: true,
                lq_preconditioner: false,
                ..d
            },
            Settings {
                relinearize_spread: 0,
                ..d
            },
            Settings {
                relinearize_spread: 3,
                ..d
            },
            Settings {
                relinearize: true,
                spread_bounded: true,
                ..d
            },
        ] {
            assert_eq!(s.check(), Err(NmpcError::InvalidSettings), "{s:?}");
        }
    }
}
