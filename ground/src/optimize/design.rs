//! Design parameters: the structure classes searched by `ground optimize` and their tilt
//! angles as a flat parameter vector.
//!
//! - PCTR and SCTR (Definitions 3.3, 3.2): `x = [β, γ]`.
//! - GTR (independently tilted rotors): `x = [β₁..β₆, γ₁..γ₆]` with
//!   `R_cri = R_z(θ_i) R_y(β_i) R_x(γ_i)`.

use fahex_core::model::{alternating, Structure, Vehicle};

/// A structure class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DesignClass {
    /// Parallel coplanar tilted rotors: 2 angles.
    Pctr,
    /// Symmetric coplanar tilted rotors: 2 angles.
    Sctr,
    /// Generically tilted rotors: 12 angles.
    Gtr,
}

impl DesignClass {
    /// `"pctr"`, `"sctr"` or `"gtr"`.
    pub fn name(&self) -> &'static str {
        match self {
            DesignClass::Pctr => "pctr",
            DesignClass::Sctr => "sctr",
            DesignClass::Gtr => "gtr",
        }
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        match self {
            DesignClass::Gtr => 12,
            _ => 2,
        }
    }

    /// The structure of parameters `x` (length [`Self::dim`]).
    pub fn structure(&self, vehicle: &Vehicle, x: &[f64]) -> Result<Structure, String> {
        let r = match self {
            DesignClass::Pctr => Structure::pctr(vehicle, x[0], x[1]),
            DesignClass::Sctr => Structure::sctr(vehicle, x[0], x[1]),
            DesignClass::Gtr => {
                let (b, g) = gtr_split(x);
                Structure::gtr(vehicle, b, g)
            }
        };
        r.map_err(|e| e.to_string())
    }

    /// The per-rotor angles `(β_i, γ_i)` of parameters `x`.
    pub fn rotor_angles(&self, x: &[f64]) -> ([f64; 6], [f64; 6]) {
        match self {
            DesignClass::Pctr => (
                core::array::from_fn(|i| alternating(i) * x[0]),
                core::array::from_fn(|i| alternating(i) * x[1]),
            ),
            DesignClass::Sctr => ([x[0]; 6], core::array::from_fn(|i| alternating(i) * x[1])),
            DesignClass::Gtr => gtr_split(x),
        }
    }

    /// The GTR parameters of the same structure.
    pub fn to_gtr(&self, x: &[f64]) -> Vec<f64> {
        let (b, g) = self.rotor_angles(x);
        b.iter().chain(g.iter()).copied().collect()
    }
}

fn gtr_split(x: &[f64]) -> ([f64; 6], [f64; 6]) {
    (
        core::array::from_fn(|i| x[i]),
        core::array::from_fn(|i| x[6 + i]),
    )
}

/// The search box: per parameter `[lo, hi]`, from one β range and one γ range.
pub fn bounds(class: DesignClass, beta: (f64, f64), gamma: (f64, f64)) -> (Vec<f64>, Vec<f64>) {
    match class {
        DesignClass::Gtr => (
            [vec![beta.0; 6], vec![gamma.0; 6]].concat(),
            [vec![beta.1; 6], vec![gamma.1; 6]].concat(),
        ),
        _ => (vec![beta.0, gamma.0], vec![beta.1, gamma.1]),
    }
}

/// A symmetric start point `sctr:B,G` or `pctr:B,G` (radians) as parameters of `class`.
/// Errors unless the start's structure belongs to `class` (any start suits GTR).
pub fn parse_start(spec: &str, class: DesignClass) -> Result<Vec<f64>, String> {
    let (c, rest) = spec
        .split_once(':')
        .ok_or_else(|| format!("`{spec}`: expected sctr:BETA,GAMMA or pctr:BETA,GAMMA"))?;
    let from = match c {
        "sctr" => DesignClass::Sctr,
        "pctr" => DesignClass::Pctr,
        "gtr" => DesignClass::Gtr,
        _ => return Err(format!("`{spec}`: unknown class `{c}`")),
    };
    let x: Vec<f64> = rest
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{spec}`: angles must be numbers (radians)"))?;
    if x.len() != from.dim() || !x.iter().all(|v| v.is_finite()) {
        return Err(format!(
            "`{spec}`: {} expects {} finite angles",
            from.name(),
            from.dim()
        ));
    }
    if from == class {
        Ok(x)
    } else if class == DesignClass::Gtr {
        Ok(from.to_gtr(&x))
    } else {
        Err(format!(
            "`{spec}`: a {} start cannot seed a {} search",
            from.name(),
            class.name()
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gtr_form_builds_the_same_structure() {
        let v = Vehicle::table_3_2();
        for class in [DesignClass::Pctr, DesignClass::Sctr] {
            let x = [0.2, -0.4];
            let a = class.structure(&v, &x).unwrap();
            let b = DesignClass::Gtr.structure(&v, &class.to_gtr(&x)).unwrap();
            assert_eq!(a, b);
        }
    }

    #[test]
    fn starts_and_bounds() {
        assert_eq!(
            parse_start("pctr:0.1,0.2", DesignClass::Gtr).unwrap(),
            vec![0.1, -0.1, 0.1, -0.1, 0.1, -0.1, 0.2, -0.2, 0.2, -0.2, 0.2, -0.2]
        );
        assert_eq!(
            parse_start("sctr:0.1,0.2", DesignClass::Sctr).unwrap(),
            vec![0.1, 0.2]
        );
        assert!(parse_start("sctr:0.1,0.2", DesignClass::Pctr).is_err());
        assert!(parse_start("sctr:0.1", DesignClass::Sctr).is_err());
        assert!(parse_start("x:0.1,0.2", DesignClass::Sctr).is_err());
        let (lo, hi) = bounds(DesignClass::Gtr, (-1.0, 1.0), (-0.5, 0.5));
        assert_eq!(lo.len(), 12);
        assert_eq!((lo[5], lo[6], hi[11]), (-1.0, -0.5, 0.5));
    }
}
