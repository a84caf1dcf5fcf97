//! The lab on the globe: the world origin's latitude, longitude and altitude, and the
//! conversion between world positions (x north, y west, z up, m) and WGS-84 coordinates for
//! the messages ground stations draw on a map. A local tangent plane (equirectangular about
//! the origin): within 1 km of the origin it differs from the ellipsoid by less than 0.1 m.

/// Earth's equatorial radius (WGS-84), m.
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// The world origin on the globe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabOrigin {
    /// Degrees (WGS-84).
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Above mean sea level, m.
    pub alt_m: f64,
}

/// A global position in MAVLink's integer units: degrees · 1e7 and millimetres AMSL.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GlobalInt {
    pub lat_e7: i32,
    pub lon_e7: i32,
    pub alt_mm: i32,
}

fn saturate_i32(x: f64) -> i32 {
    if x.is_finite() {
        x.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    } else {
        0
    }
}

impl LabOrigin {
    fn east_scale(&self) -> f64 {
        self.lat_deg.to_radians().cos()
    }

    /// The world position `p` (m) on the globe, as degrees and metres AMSL.
    pub fn to_global(&self, p: [f64; 3]) -> (f64, f64, f64) {
        let north = p[0];
        let east = -p[1];
        let lat = self.lat_deg + (north / EARTH_RADIUS_M).to_degrees();
        let lon = self.lon_deg + (east / (EARTH_RADIUS_M * self.east_scale())).to_degrees();
        (lat, lon, self.alt_m + p[2])
    }

    /// The same in MAVLink's integer units (saturated, never wrapped).
    pub fn to_global_int(&self, p: [f64; 3]) -> GlobalInt {
        let (lat, lon, alt) = self.to_global(p);
        GlobalInt {
            lat_e7: saturate_i32(lat * 1e7),
            lon_e7: saturate_i32(lon * 1e7),
            alt_mm: saturate_i32(alt * 1e3),
        }
    }

    /// World x and y (m) of a latitude and longitude (degrees).
    pub fn to_world_xy(&self, lat_deg: f64, lon_deg: f64) -> [f64; 2] {
        let north = (lat_deg - self.lat_deg).to_radians() * EARTH_RADIUS_M;
        let east = (lon_deg - self.lon_deg).to_radians() * EARTH_RADIUS_M * self.east_scale();
        [north, -east]
    }

    /// World z (m) of an altitude above mean sea level (m).
    pub fn to_world_z(&self, alt_amsl_m: f64) -> f64 {
        alt_amsl_m - self.alt_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAB: LabOrigin = LabOrigin {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    /// One metre north is 1/R rad of latitude; one metre west lowers the longitude by
    /// 1/(R cos φ₀) rad; z adds to the altitude.
    #[test]
    fn metres_to_degrees_in_closed_form() {
        let (lat, lon, alt) = LAB.to_global([1.0, 0.0, 0.0]);
        assert!((lat - LAB.lat_deg - (1.0 / EARTH_RADIUS_M).to_degrees()).abs() < 1e-12);
        assert_eq!(lon, LAB.lon_deg);
        assert_eq!(alt, 488.0);
        let (_, lon, alt) = LAB.to_global([0.0, 1.0, 2.5]);
        let per_m = (1.0 / (EARTH_RADIUS_M * LAB.lat_deg.to_radians().cos())).to_degrees();
        assert!((LAB.lon_deg - lon - per_m).abs() < 1e-12);
        assert_eq!(alt, 490.5);
    }

    /// World → global (integer units) → world returns within the integer resolution (1e-7
    /// degrees of latitude is 11 mm).
    #[test]
    fn round_trip_within_the_integer_resolution() {
        for p in [[0.0, 0.0, 0.0], [3.2, -1.7, 0.8], [-250.0, 400.0, 12.345]] {
            let g = LAB.to_global_int(p);
            let xy = LAB.to_world_xy(f64::from(g.lat_e7) * 1e-7, f64::from(g.lon_e7) * 1e-7);
            let z = LAB.to_world_z(f64::from(g.alt_mm) * 1e-3);
            assert!((xy[0] - p[0]).abs() < 0.012, "{p:?} {xy:?}");
            assert!((xy[1] - p[1]).abs() < 0.012, "{p:?} {xy:?}");
            assert!((z - p[2]).abs() <= 0.0005 + 1e-9, "{p:?} {z}");
        }
    }

    #[test]
    fn absurd_positions_saturate() {
        let g = LAB.to_global_int([0.0, 0.0, 1e12]);
        assert_eq!(g.alt_mm, i32::MAX);
        assert_eq!(LAB.to_global_int([f64::NAN, 0.0, 0.0]).lat_e7, 0);
    }
}
