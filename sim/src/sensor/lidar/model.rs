//! The spinning multi-beam LiDAR: presets, the resolved model and the point type.

use parry3d::math::{Pose, Vector};
use serde::{Deserialize, Serialize};

use crate::class::{Class, UNKNOWN_LABEL};
use crate::scenario::spec::LidarSpec;

/// The resolved LiDAR model: a preset with the scenario's overrides applied.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarModel {
    /// Beams (rings); ring 0 is the top beam, as in RELLIS-3D's files.
    pub beams: usize,
    /// Columns per revolution.
    pub columns: usize,
    /// Elevation of each ring, radians, ring 0 first (highest).
    pub elevations_rad: Vec<f32>,
    /// Revolutions per second, hertz (one scan per revolution).
    pub rotation_hz: f32,
    /// Returns nearer than this are discarded, metres.
    pub min_range_m: f32,
    /// Maximum range, metres.
    pub max_range_m: f32,
    /// Standard deviation of the Gaussian range noise, metres.
    pub range_noise_std_m: f32,
    /// Dropout probability at zero intensity (linear to 0 at `dropout_intensity_limit`).
    pub dropout_zero_intensity: f32,
    /// Intensity above which the intensity-dependent dropout is 0.
    pub dropout_intensity_limit: f32,
    /// Dropout probability of every return.
    pub dropout_general: f32,
    /// Wet ground in [0, 1]: wet soil, road, grass and rubble return less light (their
    /// reflectance scaled by `1 - 0.6 * wetness`: water on the surface reflects the beam away),
    /// so the intensity-dependent dropout takes more of them.
    pub wetness: f32,
    /// Mount of the LiDAR on the vehicle.
    pub base_from_lidar: Pose,
}

impl LidarModel {
    /// Resolves a scenario's LiDAR at the given rotation rate.
    pub fn from_spec(spec: &LidarSpec, rotation_hz: f32) -> LidarModel {
        let (beams, columns, top, bottom) = spec.preset.geometry();
        let beams = spec.beams.unwrap_or(beams) as usize;
        let columns = spec.columns.unwrap_or(columns) as usize;
        let top: f32 = spec.elevation_max_deg.unwrap_or(top);
        let bottom: f32 = spec.elevation_min_deg.unwrap_or(bottom);
        let elevations_rad = (0..beams)
            .map(|r| {
                let f = if beams > 1 { r as f32 / (beams - 1) as f32 } else { 0.5 };
                (top + f * (bottom - top)).to_radians()
            })
            .collect();
        let [x, y, z] = spec.mount_xyz_m;
        LidarModel {
            beams,
            columns,
            elevations_rad,
            rotation_hz,
            min_range_m: 0.3,
            max_range_m: spec.max_range_m,
            range_noise_std_m: spec.range_noise_std_m,
            dropout_zero_intensity: spec.dropout_zero_intensity,
            dropout_intensity_limit: spec.dropout_intensity_limit,
            dropout_general: spec.dropout_general,
            wetness: 0.0,
            base_from_lidar: Pose::from_translation(Vector::new(x, y, z)),
        }
    }

    /// Rays per scan.
    pub fn rays(&self) -> usize {
        self.beams * self.columns
    }

    /// Azimuth of a column, radians: the head spins clockwise seen from above (as an Ouster),
    /// column 0 looking backwards (+pi), column columns/2 straight ahead (0).
    pub fn azimuth_rad(&self, column: usize) -> f32 {
        std::f32::consts::PI - std::f32::consts::TAU * column as f32 / self.columns as f32
    }

    /// When the sweep looks along `direction` (LiDAR frame; its azimuth only), seconds after
    /// the scan's start: the time a camera looking that way is triggered, as rigs that sync a
    /// camera to a spinning LiDAR do (nuScenes fires each camera as the top LiDAR sweeps across
    /// the middle of its field of view).
    pub fn time_facing_s(&self, direction: Vector) -> f32 {
        let az = direction.y.atan2(direction.x);
        // azimuth = pi - tau * column / columns, so column = (pi - azimuth) / tau * columns.
        let turns = (std::f32::consts::PI - az) / std::f32::consts::TAU;
        turns.rem_euclid(1.0) / self.rotation_hz
    }

    /// Time of a column after the scan's start, seconds.
    pub fn column_time_s(&self, column: usize) -> f32 {
        column as f32 / (self.columns as f32 * self.rotation_hz)
    }

    /// Unit direction of a ray in the LiDAR frame.
    pub fn ray_dir(&self, ring: usize, column: usize) -> Vector {
        let (el, az) = (self.elevations_rad[ring], self.azimuth_rad(column));
        Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
    }

    /// The cosine and sine of every ring's elevation, for [`LidarModel::column_dirs`].
    pub fn elevation_cos_sin(&self) -> Vec<(f32, f32)> {
        self.elevations_rad.iter().map(|e| (e.cos(), e.sin())).collect()
    }

    /// Appends the unit directions of every ring of `column` (LiDAR frame), ring 0 first:
    /// [`LidarModel::ray_dir`] to the bit, with the azimuth's cosine and sine taken once per
    /// column and the elevations' from `elevation_cos_sin` (four calls of `sin` or `cos` per
    /// ray were about 5% of a scan's casting).
    pub fn column_dirs(&self, column: usize, elevation_cos_sin: &[(f32, f32)], out: &mut Vec<Vector>) {
        let az = self.azimuth_rad(column);
        let (ca, sa) = (az.cos(), az.sin());
        out.extend(
            elevation_cos_sin
                .iter()
                .map(|&(ce, se)| Vector::new(ce * ca, ce * sa, se)),
        );
    }

    /// The same LiDAR over ground of wetness `wetness` in [0, 1].
    pub fn with_wetness(mut self, wetness: f32) -> LidarModel {
        self.wetness = wetness.clamp(0.0, 1.0);
        self
    }

    /// The reflectance of `class` under this model's weather.
    pub fn reflectance(&self, class: Class) -> f32 {
        let wet = matches!(
            class,
            Class::Road | Class::Grass | Class::Dirt | Class::Rubble | Class::Void
        );
        reflectance(class) * if wet { 1.0 - 0.6 * self.wetness } else { 1.0 }
    }

    /// Turns the noise and dropout off (for tests and exact geometry).
    pub fn noiseless(mut self) -> LidarModel {
        self.range_noise_std_m = 0.0;
        self.dropout_zero_intensity = 0.0;
        self.dropout_general = 0.0;
        self
    }
}

/// Share of the returned power by class: a near-infrared reflectance (water reflects
/// specularly away from the sensor, hence its low value and frequent dropouts).
pub fn reflectance(class: Class) -> f32 {
    match class {
        Class::Void => 0.30,
        Class::Dynamic => 0.70,
        Class::Static => 0.55,
        Class::Road => 0.22,
        Class::Grass => 0.50,
        Class::Dirt => 0.30,
        Class::Puddle => 0.03,
        Class::Rubble => 0.35,
        Class::Tree => 0.45,
        Class::Bush => 0.50,
    }
}

/// One ray of a scan. A ray with no return has `range_m == 0`, all coordinates and the
/// intensity 0 (as RELLIS-3D stores them) and `class == UNKNOWN_LABEL`.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct LidarPoint {
    /// Position in the LiDAR frame at the time of its column, metres.
    pub x: f32,
    pub y: f32,
    pub z: f32,
    /// Return intensity in [0, 1].
    pub intensity: f32,
    /// Measured range, metres (0: no return).
    pub range_m: f32,
    pub ring: u16,
    pub column: u16,
    /// Time of the column after the scan's start, seconds.
    pub time_offset_s: f32,
    /// Exact class index of what the ray hit, or `UNKNOWN_LABEL`.
    pub class: u8,
    /// Instance id of what the ray hit (0: terrain or no return).
    pub instance_id: u32,
}

impl LidarPoint {
    /// True when the ray returned.
    pub fn is_return(&self) -> bool {
        self.range_m > 0.0
    }

    /// A ray with no return.
    pub fn no_return(ring: usize, column: usize, time_offset_s: f32) -> LidarPoint {
        LidarPoint {
            ring: ring as u16,
            column: column as u16,
            time_offset_s,
            class: UNKNOWN_LABEL,
            ..Default::default()
        }
    }

    /// Position as a vector.
    pub fn position(&self) -> Vector {
        Vector::new(self.x, self.y, self.z)
    }
}

/// One revolution: every ray, organised as RELLIS-3D does (index = column * beams + ring).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scan {
    pub beams: usize,
    pub columns: usize,
    /// Time of the scan's start (column 0), seconds of simulated time.
    pub stamp_s: f64,
    pub points: Vec<LidarPoint>,
}

impl Scan {
    /// The returned points.
    pub fn returns(&self) -> impl Iterator<Item = &LidarPoint> {
        self.points.iter().filter(|p| p.is_return())
    }

    /// Positions of the returned points, `[x, y, z]` in the LiDAR frame.
    pub fn return_positions(&self) -> impl Iterator<Item = [f32; 3]> + '_ {
        self.returns().map(|p| [p.x, p.y, p.z])
    }

    /// The point of one ray.
    pub fn point(&self, ring: usize, column: usize) -> &LidarPoint {
        &self.points[column * self.beams + ring]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wet_ground_returns_less_light_and_objects_do_not_change() {
        let dry = LidarModel::from_spec(&LidarSpec::default(), 10.0);
        let wet = dry.clone().with_wetness(0.5);
        assert_eq!(dry.reflectance(Class::Grass), 0.50);
        assert!((wet.reflectance(Class::Grass) - 0.35).abs() < 1e-6);
        assert!((wet.reflectance(Class::Road) - 0.22 * 0.7).abs() < 1e-6);
        assert_eq!(wet.reflectance(Class::Tree), dry.reflectance(Class::Tree));
        assert_eq!(wet.reflectance(Class::Puddle), dry.reflectance(Class::Puddle));
        assert_eq!(dry.clone().with_wetness(3.0).wetness, 1.0);
    }

    #[test]
    fn the_sweep_faces_ahead_half_a_turn_after_it_starts() {
        let m = LidarModel::from_spec(&LidarSpec::default(), 10.0);
        let at = |x: f32, y: f32| m.time_facing_s(Vector::new(x, y, 0.3));
        // Column 0 looks backwards; clockwise seen from above: left, ahead, right.
        assert!(at(-1.0, 0.0) < 1e-6 || (at(-1.0, 0.0) - 0.1).abs() < 1e-6);
        assert!((at(0.0, 1.0) - 0.025).abs() < 1e-6);
        assert!((at(1.0, 0.0) - 0.05).abs() < 1e-6);
        assert!((at(0.0, -1.0) - 0.075).abs() < 1e-6);
        // The column of that time looks that way.
        let column = (at(1.0, 0.0) * m.rotation_hz * m.columns as f32).round() as usize;
        assert!(m.azimuth_rad(column).abs() < 1e-6);
        assert!((m.column_time_s(column) - at(1.0, 0.0)).abs() < 1e-6);
    }
}
