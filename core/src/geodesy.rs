//! Geodesy: WGS84 geodetic coordinates <-> ECEF <-> the local NED frame
//! about a reference point (the plant's origin, or home).
//!
//! It owns the one conversion every crate uses between what the ground
//! station and the autopilot speak (latitude, longitude, altitude above the
//! WGS84 ellipsoid) and what guidance and the SITL compute in (north, east,
//! down metres). Seed thesis, section 1.1.1: WGS 84 is a right-handed
//! Earth-centred Earth-fixed frame (Z to the conventional pole, X to the
//! reference meridian on the equator, Y completing it 90 degrees east), and
//! the local NED frame has N and E in the plane tangent to the ellipsoid at
//! its origin and D along the normal, downwards.
//!
//! The conversion is exact (through ECEF, not a flat-earth approximation),
//! so that a plant a few kilometres across stays consistent to the
//! millimetre; a point far from the origin has a positive `down` because
//! the ellipsoid curves away below the tangent plane.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// WGS84 semi-major axis, metres.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared, e^2 = f (2 - f).
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);

/// Lowest altitude accepted: far enough from the Earth's centre for the
/// ECEF -> geodetic iteration to converge, far below any real terrain.
const MIN_ALT_M: f64 = -100_000.0;

/// Why a geodetic point was refused; names the field at fault.
pub type GeodesyError = crate::range::OutOfRange;

/// A point in WGS84 geodetic coordinates: degrees, and metres above the
/// ellipsoid (not above mean sea level).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct GeoPoint {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

impl GeoPoint {
    /// A checked point: see [`GeoPoint::validate`].
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Result<Self, GeodesyError> {
        let p = Self {
            lat_deg,
            lon_deg,
            alt_m,
        };
        p.validate()?;
        Ok(p)
    }

    /// Latitude in [-90, 90], longitude in [-180, 180], altitude finite and
    /// above -100 km.
    pub fn validate(&self) -> Result<(), GeodesyError> {
        let check =
            |field: &'static str, ok, what, value| GeodesyError::check(field, ok, what, value);
        let lat = self.lat_deg;
        check(
            "lat_deg",
            lat.is_finite() && (-90.0..=90.0).contains(&lat),
            "between -90 and 90 degrees",
            lat,
        )?;
        let lon = self.lon_deg;
        check(
            "lon_deg",
            lon.is_finite() && (-180.0..=180.0).contains(&lon),
            "between -180 and 180 degrees",
            lon,
        )?;
        let alt = self.alt_m;
        check(
            "alt_m",
            alt.is_finite() && alt >= MIN_ALT_M,
            "finite and above -100 km",
            alt,
        )
    }

    /// Earth-centred Earth-fixed coordinates, metres.
    pub fn to_ecef(&self) -> [f64; 3] {
        let (lat, lon) = (self.lat_deg.to_radians(), self.lon_deg.to_radians());
        let n = prime_vertical_radius(lat);
        let h = self.alt_m;
        [
            (n + h) * lat.cos() * lon.cos(),
            (n + h) * lat.cos() * lon.sin(),
            (n * (1.0 - WGS84_E2) + h) * lat.sin(),
        ]
    }

    /// The geodetic point of ECEF coordinates (metres).
    pub fn from_ecef(xyz: [f64; 3]) -> Self {
        let [x, y, z] = xyz;
        let p = x.hypot(y);
        // Fixed point on the latitude: each step shrinks the error by about
        // e^2 (~1/150), and the form stays well defined at the poles where
        // p = 0 (unlike the h = p / cos(lat) - N form).
        let mut lat = z.atan2(p * (1.0 - WGS84_E2));
        for _ in 0..12 {
            let n = prime_vertical_radius(lat);
            let next = (z + WGS84_E2 * n * lat.sin()).atan2(p);
            let done = (next - lat).abs() < 1e-15;
            lat = next;
            if done {
                break;
            }
        }
        let n = prime_vertical_radius(lat);
        // Altitude along the normal, valid at every latitude.
        let alt = p * lat.cos() + z * lat.sin() - WGS84_A * WGS84_A / n;
        Self {
            lat_deg: lat.to_degrees(),
            lon_deg: y.atan2(x).to_degrees(),
            alt_m: alt,
        }
    }
}

/// Radius of curvature in the prime vertical, N(lat), metres.
fn prime_vertical_radius(lat_rad: f64) -> f64 {
    WGS84_A / (1.0 - WGS84_E2 * lat_rad.sin().powi(2)).sqrt()
}

/// The local NED frame about a reference point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    origin: GeoPoint,
    origin_ecef: Vector3<f64>,
    /// Rotation taking ECEF vectors to NED.
    ecef_to_ned: Matrix3<f64>,
}

impl LocalFrame {
    /// The frame with its origin at `origin` (checked: see
    /// [`GeoPoint::validate`]).
    pub fn new(origin: GeoPoint) -> Result<Self, GeodesyError> {
        origin.validate()?;
        let (lat, lon) = (origin.lat_deg.to_radians(), origin.lon_deg.to_radians());
        let (sl, cl, so, co) = (lat.sin(), lat.cos(), lon.sin(), lon.cos());
        let ecef_to_ned = Matrix3::new(
            -sl * co,
            -sl * so,
            cl,
            -so,
            co,
            0.0,
            -cl * co,
            -cl * so,
            -sl,
        );
        Ok(Self {
            origin,
            origin_ecef: Vector3::from(origin.to_ecef()),
            ecef_to_ned,
        })
    }

    pub fn origin(&self) -> GeoPoint {
        self.origin
    }

    /// (north, east, down) metres of a geodetic point.
    pub fn to_ned(&self, p: &GeoPoint) -> [f64; 3] {
        let d = Vector3::from(p.to_ecef()) - self.origin_ecef;
        (self.ecef_to_ned * d).into()
    }

    /// The geodetic point at (north, east, down) metres.
    pub fn to_geo(&self, ned: [f64; 3]) -> GeoPoint {
        let ecef = self.origin_ecef + self.ecef_to_ned.transpose() * Vector3::from(ned);
        GeoPoint::from_ecef(ecef.into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn milan() -> LocalFrame {
        LocalFrame::new(GeoPoint::new(45.4642, 9.19, 120.0).unwrap()).unwrap()
    }

    #[test]
    fn ecef_of_known_points() {
        let eq = GeoPoint::new(0.0, 0.0, 0.0).unwrap().to_ecef();
        assert!((eq[0] - WGS84_A).abs() < 1e-9 && eq[1].abs() < 1e-9 && eq[2].abs() < 1e-9);
        let pole = GeoPoint::new(90.0, 0.0, 0.0).unwrap().to_ecef();
        let b = WGS84_A * (1.0 - WGS84_F);
        assert!((pole[2] - b).abs() < 1e-6 && pole[0].abs() < 1e-6);
        let back = GeoPoint::from_ecef([0.0, 0.0, b + 10.0]);
        assert!((back.lat_deg - 90.0).abs() < 1e-12 && (back.alt_m - 10.0).abs() < 1e-6);
    }

    #[test]
    fn round_trip_within_a_millimetre_over_ten_km() {
        let f = milan();
        let mut worst: f64 = 0.0;
        for i in -10..=10 {
            for j in -10..=10 {
                for d in [-500.0, -50.0, 0.0, 30.0] {
                    let ned = [i as f64 * 1000.0, j as f64 * 1000.0, d];
                    let back = f.to_ned(&f.to_geo(ned));
                    for k in 0..3 {
                        worst = worst.max((back[k] - ned[k]).abs());
                    }
                }
            }
        }
        assert!(worst < 1e-3, "worst round-trip error {worst} m");
        // And the other way round, geodetic -> NED -> geodetic.
        let p = GeoPoint::new(45.5, 9.25, 300.0).unwrap();
        let q = f.to_geo(f.to_ned(&p));
        assert!((q.lat_deg - p.lat_deg).abs() < 1e-10);
        assert!((q.lon_deg - p.lon_deg).abs() < 1e-10);
        assert!((q.alt_m - p.alt_m).abs() < 1e-3);
    }

    #[test]
    fn one_degree_of_latitude_near_45_is_111_km_north() {
        let f = LocalFrame::new(GeoPoint::new(44.5, 9.0, 0.0).unwrap()).unwrap();
        let [n, e, d] = f.to_ned(&GeoPoint::new(45.5, 9.0, 0.0).unwrap());
        // Meridian arc of 1 degree at 45 deg: M * pi / 180 with
        // M = a (1 - e^2) / (1 - e^2 sin^2 45)^1.5 = 6367.38 km.
        let m = WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * 0.5f64).powf(1.5);
        let arc = m * 1f64.to_radians();
        assert!((arc - 111_131.8).abs() < 0.1);
        // The chord is shorter than the arc by arc^3 / (24 M^2) (1.4 m)...
        let chord = (n * n + e * e + d * d).sqrt();
        assert!((chord - (arc - arc.powi(3) / (24.0 * m * m))).abs() < 0.5);
        // ...and dips below the tangent plane by about arc^2 / (2 R).
        assert!((n - 111_126.1).abs() < 1.0, "north {n}");
        assert!(e.abs() < 1e-6);
        assert!((d - arc * arc / (2.0 * m)).abs() < 5.0, "down {d}");
    }

    #[test]
    fn small_offsets_match_the_radii_of_curvature() {
        let f = milan();
        let lat = 45.4642f64.to_radians();
        let w = (1.0 - WGS84_E2 * lat.sin().powi(2)).sqrt();
        let (m, n) = (WGS84_A * (1.0 - WGS84_E2) / w.powi(3), WGS84_A / w);
        let north = f.to_geo([100.0, 0.0, 0.0]);
        let east = f.to_geo([0.0, 100.0, 0.0]);
        let dlat = (north.lat_deg - 45.4642).to_radians();
        let dlon = (east.lon_deg - 9.19).to_radians();
        assert!((dlat * (m + 120.0) - 100.0).abs() < 1e-3);
        assert!((dlon * (n + 120.0) * lat.cos() - 100.0).abs() < 1e-3);
        let up = f.to_geo([0.0, 0.0, -10.0]);
        assert!((up.alt_m - 130.0).abs() < 1e-6);
    }

    #[test]
    fn bad_points_are_refused_naming_the_field() {
        let e = GeoPoint::new(91.0, 0.0, 0.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "lat_deg must be between -90 and 90 degrees, got 91"
        );
        let e = GeoPoint::new(0.0, f64::NAN, 0.0).unwrap_err();
        assert!(e.to_string().starts_with("lon_deg "), "{e}");
        let e = LocalFrame::new(GeoPoint {
            lat_deg: 10.0,
            lon_deg: 0.0,
            alt_m: f64::INFINITY,
        })
        .unwrap_err();
        assert!(e.to_string().starts_with("alt_m "), "{e}");
    }
}
