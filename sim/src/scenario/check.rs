//! Loading and checking scenario files: parse into [`ScenarioSpec`], then validate into a
//! [`Scenario`]. Every error names the file, the field and the value.

use std::path::Path;

use crate::scenario::spec::*;

/// The embedded default scenario (`scenarios/default.toml`), compiled in so the harness runs
/// from any directory.
pub const DEFAULT_SCENARIO_TOML: &str = include_str!("../../../scenarios/default.toml");

/// The tiny scenario used by tests (`scenarios/ci.toml`), compiled in for the same reason.
pub const CI_SCENARIO_TOML: &str = include_str!("../../../scenarios/ci.toml");

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {file}: {error}")]
    Read { file: String, error: std::io::Error },
    #[error("{file}: field `{field}`: {message}")]
    Parse {
        file: String,
        field: String,
        message: String,
    },
    /// Every check the scenario failed, one line each.
    #[error("{}", .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("\n"))]
    Invalid(Vec<FieldError>),
}

/// One failed check: the file, the field, its value and why it is wrong.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{file}: field `{field}` = {value}: {reason}")]
pub struct FieldError {
    pub file: String,
    pub field: String,
    pub value: String,
    pub reason: String,
}

/// A checked scenario: every value is in range and consistent.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Name for run folders (the `name` field, or the file stem).
    pub name: String,
    /// Where it came from: a path, or `<embedded default>`.
    pub origin: String,
    /// The checked specification (its `name` is resolved).
    pub spec: ScenarioSpec,
}

impl Scenario {
    /// Reads and checks a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| ScenarioError::Read {
            file: file.clone(),
            error,
        })?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self::from_toml_str(&text, &file, &stem)
    }

    /// The embedded default scenario.
    pub fn embedded_default() -> Scenario {
        Self::from_toml_str(DEFAULT_SCENARIO_TOML, "<embedded scenarios/default.toml>", "default")
            .expect("the embedded default scenario is valid (tested)")
    }

    /// The embedded CI scenario.
    pub fn embedded_ci() -> Scenario {
        Self::from_toml_str(CI_SCENARIO_TOML, "<embedded scenarios/ci.toml>", "ci")
            .expect("the embedded CI scenario is valid (tested)")
    }

    /// Parses and checks scenario text; `origin` names it in errors, `default_name` is used
    /// when the file has no `name`.
    pub fn from_toml_str(text: &str, origin: &str, default_name: &str) -> Result<Scenario, ScenarioError> {
        let parse_error = |field: String, message: String| ScenarioError::Parse {
            file: origin.to_string(),
            field,
            message,
        };
        let deserializer =
            toml::Deserializer::parse(text).map_err(|e| parse_error("<document>".into(), e.to_string()))?;
        let spec: ScenarioSpec = serde_path_to_error::deserialize(deserializer).map_err(|e| {
            let field = e.path().to_string();
            parse_error(field, e.into_inner().to_string().trim_end().to_string())
        })?;
        Self::from_spec(spec, origin, default_name)
    }

    /// Checks a parsed specification.
    pub fn from_spec(mut spec: ScenarioSpec, origin: &str, default_name: &str) -> Result<Scenario, ScenarioError> {
        let mut check = Checker {
            file: origin,
            errors: Vec::new(),
        };
        check.spec(&spec);
        if !check.errors.is_empty() {
            return Err(ScenarioError::Invalid(check.errors));
        }
        let name = spec.name.clone().unwrap_or_else(|| default_name.to_string());
        spec.name = Some(name.clone());
        Ok(Scenario {
            name,
            origin: origin.to_string(),
            spec,
        })
    }

    /// Serialises the resolved specification as TOML (stored beside every run's results).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(&self.spec).expect("a checked scenario serialises")
    }
}

struct Checker<'a> {
    file: &'a str,
    errors: Vec<FieldError>,
}

impl Checker<'_> {
    fn fail(&mut self, field: &str, value: impl std::fmt::Debug, reason: impl Into<String>) {
        self.errors.push(FieldError {
            file: self.file.to_string(),
            field: field.to_string(),
            value: format!("{value:?}"),
            reason: reason.into(),
        });
    }

    fn range(&mut self, field: &str, value: f32, lo: f32, hi: f32) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.fail(field, value, format!("must be in [{lo}, {hi}]"));
        }
    }

    fn range_u(&mut self, field: &str, value: u32, lo: u32, hi: u32) {
        if !(lo..=hi).contains(&value) {
            self.fail(field, value, format!("must be in [{lo}, {hi}]"));
        }
    }

    fn pair(&mut self, field: &str, value: [f32; 2], lo: f32, hi: f32) {
        self.range(&format!("{field}[0]"), value[0], lo, hi);
        self.range(&format!("{field}[1]"), value[1], lo, hi);
        if value[0] > value[1] {
            self.fail(
                field,
                value,
                "the first (smallest) must not exceed the second (largest)",
            );
        }
    }

    fn spec(&mut self, s: &ScenarioSpec) {
        if let Some(name) = &s.name {
            let ok = !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !ok {
                self.fail(
                    "name",
                    name,
                    "must be non-empty ASCII letters, digits, '-' or '_' (it names a folder)",
                );
            }
        }
        self.world(&s.world);
        self.drive(&s.drive);
        self.lidar(&s.sensors.lidar);
        self.camera(&s.sensors.camera);
        self.weather(&s.weather);
        self.range_u("split.train_sequences", s.split.train_sequences, 1, 64);
        self.range_u("split.eval_sequences", s.split.eval_sequences, 1, 16);
        self.range_u("split.validation_sequences", s.split.validation_sequences, 0, 16);
        if let Some(frames) = s.split.validation_frames {
            self.range_u("split.validation_frames", frames, 1, s.drive.frames.max(1));
        }
        let (worlds, sequences) = (s.split.train_worlds, s.split.train_sequences);
        if !(1..=sequences.max(1)).contains(&worlds) {
            self.fail(
                "split.train_worlds",
                worlds,
                format!("must be in [1, split.train_sequences = {sequences}]: each world needs a sequence"),
            );
        }
        self.across(s);
    }

    /// Rules between fields: what a later stage needs of the scenario as a whole.
    fn across(&mut self, s: &ScenarioSpec) {
        let w = &s.world;
        let rd = &w.roads;
        // The road layout keeps centrelines `width_m + 2` from the world's edges.
        let margin = rd.width_m + 2.0;
        let smallest = w.size_x_m.min(w.size_y_m);
        if rd.loops >= 1 && smallest < 2.0 * margin + 1.0 {
            self.fail(
                if w.size_x_m <= w.size_y_m {
                    "world.size_x_m"
                } else {
                    "world.size_y_m"
                },
                smallest,
                format!(
                    "too small for a road of world.roads.width_m = {}: needs at least {} m (2 x (width + 2) + 1)",
                    rd.width_m,
                    2.0 * margin + 1.0
                ),
            );
        }
        match s.drive.path {
            DrivePath::RoadLoop if rd.loops == 0 => self.fail(
                "drive.path",
                "road_loop",
                "needs a road loop: set world.roads.loops >= 1",
            ),
            DrivePath::RoadLoop => {}
        }
        if s.split.eval_world == EvalWorld::Unseen && s.split.eval_world_seed == Some(w.seed) {
            self.fail(
                "split.eval_world_seed",
                w.seed,
                "is the training world's seed: the evaluation world would not be unseen",
            );
        }
        if let Some(seed) = s.split.validation_world_seed
            && s.split.validation_sequences > 0
            && s.taken_seeds().contains(&seed)
        {
            self.fail(
                "split.validation_world_seed",
                seed,
                "is a training world's or the evaluation world's seed: the validation world must be a world of its own",
            );
        }
        // Overrides of a LiDAR preset keep the ring order: ring 0 is the top beam.
        let l = &s.sensors.lidar;
        let (_, _, top, bottom) = l.preset.geometry();
        let (hi, lo) = (
            l.elevation_max_deg.unwrap_or(top),
            l.elevation_min_deg.unwrap_or(bottom),
        );
        if lo >= hi {
            let (field, value) = match (l.elevation_max_deg, l.elevation_min_deg) {
                (Some(_), None) => ("sensors.lidar.elevation_max_deg", hi),
                _ => ("sensors.lidar.elevation_min_deg", lo),
            };
            self.fail(
                field,
                value,
                format!("the bottom beam ({lo} deg) must be below the top beam ({hi} deg)"),
            );
        }
    }

    fn world(&mut self, w: &WorldSpec) {
        self.range("world.size_x_m", w.size_x_m, 10.0, 2000.0);
        self.range("world.size_y_m", w.size_y_m, 10.0, 2000.0);
        self.range("world.cell_size_m", w.cell_size_m, 0.02, 1.0);
        let cells = (w.size_x_m / w.cell_size_m) as f64 * (w.size_y_m / w.cell_size_m) as f64;
        if cells > 1.0e8 {
            self.fail(
                "world.cell_size_m",
                w.cell_size_m,
                format!("gives {cells:.0} cells; at most 1e8 fit in memory"),
            );
        }
        let r = &w.relief;
        self.range("world.relief.amplitude_m", r.amplitude_m, 0.0, 50.0);
        self.range("world.relief.wavelength_m", r.wavelength_m, 5.0, 5000.0);
        self.range_u("world.relief.octaves", r.octaves, 1, 10);
        self.range("world.relief.persistence", r.persistence, 0.0, 0.999);
        let m = &r.micro;
        for (field, v) in [
            ("road_m", m.road_m),
            ("grass_m", m.grass_m),
            ("dirt_m", m.dirt_m),
            ("rubble_m", m.rubble_m),
            ("void_m", m.void_m),
        ] {
            self.range(&format!("world.relief.micro.{field}"), v, 0.0, 1.0);
        }
        let c = &w.coverage;
        for (field, v) in [
            ("dirt", c.dirt),
            ("rubble", c.rubble),
            ("puddle", c.puddle),
            ("void", c.void),
        ] {
            self.range(&format!("world.coverage.{field}"), v, 0.0, 1.0);
        }
        let sum = c.dirt + c.rubble + c.puddle + c.void;
        if sum > 0.9 {
            self.fail(
                "world.coverage",
                sum,
                "dirt + rubble + puddle + void must not exceed 0.9",
            );
        }
        let rd = &w.roads;
        self.range_u("world.roads.loops", rd.loops, 0, 4);
        self.range_u("world.roads.branches", rd.branches, 0, 8);
        self.range("world.roads.loop_radius_frac", rd.loop_radius_frac, 0.1, 0.45);
        self.range("world.roads.wiggle", rd.wiggle, 0.0, 0.5);
        self.range("world.roads.width_m", rd.width_m, 1.0, 20.0);
        self.range("world.roads.shoulder_m", rd.shoulder_m, 0.0, 10.0);
        self.range("world.roads.max_grade", rd.max_grade, 0.01, 0.5);
        self.range("world.roads.potholes_per_km", rd.potholes_per_km, 0.0, 500.0);
        if rd.branches > 0 && rd.loops == 0 {
            self.fail(
                "world.roads.branches",
                rd.branches,
                "branches start from a loop: set world.roads.loops >= 1",
            );
        }
        let v = &w.vegetation;
        self.range(
            "world.vegetation.tree_density_per_ha",
            v.tree_density_per_ha,
            0.0,
            2000.0,
        );
        self.range(
            "world.vegetation.bush_density_per_ha",
            v.bush_density_per_ha,
            0.0,
            5000.0,
        );
        self.range("world.vegetation.clustering", v.clustering, 0.0, 1.0);
        self.pair("world.vegetation.tree_height_m", v.tree_height_m, 1.0, 60.0);
        self.pair("world.vegetation.bush_height_m", v.bush_height_m, 0.2, 5.0);
        self.range("world.vegetation.road_clearance_m", v.road_clearance_m, 0.0, 50.0);
        let o = &w.objects;
        self.range("world.objects.rock_density_per_ha", o.rock_density_per_ha, 0.0, 2000.0);
        self.range("world.objects.log_density_per_ha", o.log_density_per_ha, 0.0, 500.0);
        self.range_u("world.objects.poles", o.poles, 0, 1000);
        self.range_u("world.objects.fences", o.fences, 0, 200);
        self.range_u("world.objects.buildings", o.buildings, 0, 100);
        let a = &w.actors;
        self.range_u("world.actors.people", a.people, 0, 200);
        self.range_u("world.actors.vehicles", a.vehicles, 0, 50);
        self.range("world.actors.person_speed_mps", a.person_speed_mps, 0.1, 5.0);
        self.range("world.actors.vehicle_speed_mps", a.vehicle_speed_mps, 0.5, 30.0);
        if a.vehicles > 0 && rd.loops == 0 {
            self.fail(
                "world.actors.vehicles",
                a.vehicles,
                "vehicles drive the road loops: set world.roads.loops >= 1",
            );
        }
    }

    fn drive(&mut self, d: &DriveSpec) {
        self.range("drive.speed_mps", d.speed_mps, 0.5, 30.0);
        self.range("drive.frame_rate_hz", d.frame_rate_hz, 1.0, 50.0);
        self.range_u("drive.frames", d.frames, 1, 100_000);
        self.range("drive.physics_rate_hz", d.physics_rate_hz, 50.0, 2000.0);
        self.range("drive.pose_drift_m_per_m", d.pose_drift_m_per_m, 0.0, 0.1);
        self.range("drive.yaw_drift_deg_per_m", d.yaw_drift_deg_per_m, 0.0, 1.0);
        if d.physics_rate_hz < d.frame_rate_hz {
            self.fail(
                "drive.physics_rate_hz",
                d.physics_rate_hz,
                "must be at least drive.frame_rate_hz",
            );
        }
    }

    fn lidar(&mut self, l: &LidarSpec) {
        if let Some(b) = l.beams {
            self.range_u("sensors.lidar.beams", b, 1, 256);
        }
        if let Some(c) = l.columns {
            self.range_u("sensors.lidar.columns", c, 16, 8192);
        }
        if let Some(e) = l.elevation_max_deg {
            self.range("sensors.lidar.elevation_max_deg", e, -90.0, 90.0);
        }
        if let Some(e) = l.elevation_min_deg {
            self.range("sensors.lidar.elevation_min_deg", e, -90.0, 90.0);
        }
        self.range("sensors.lidar.max_range_m", l.max_range_m, 1.0, 500.0);
        self.range("sensors.lidar.range_noise_std_m", l.range_noise_std_m, 0.0, 1.0);
        self.range(
            "sensors.lidar.dropout_zero_intensity",
            l.dropout_zero_intensity,
            0.0,
            1.0,
        );
        self.range(
            "sensors.lidar.dropout_intensity_limit",
            l.dropout_intensity_limit,
            1e-3,
            1.0,
        );
        self.range("sensors.lidar.dropout_general", l.dropout_general, 0.0, 1.0);
        for (i, v) in l.mount_xyz_m.iter().enumerate() {
            self.range(&format!("sensors.lidar.mount_xyz_m[{i}]"), *v, -10.0, 10.0);
        }
    }

    fn camera(&mut self, c: &CameraSpec) {
        self.range_u("sensors.camera.width_px", c.width_px, 16, 4096);
        self.range_u("sensors.camera.height_px", c.height_px, 16, 4096);
        for (field, v) in [("fx_px", c.fx_px), ("fy_px", c.fy_px)] {
            if let Some(v) = v {
                self.range(&format!("sensors.camera.{field}"), v, 1.0, 1.0e5);
            }
        }
        if let Some(v) = c.cx_px {
            self.range("sensors.camera.cx_px", v, 0.0, c.width_px as f32);
        }
        if let Some(v) = c.cy_px {
            self.range("sensors.camera.cy_px", v, 0.0, c.height_px as f32);
        }
        for (i, v) in c.lidar_from_camera_xyz_m.iter().enumerate() {
            self.range(&format!("sensors.camera.lidar_from_camera_xyz_m[{i}]"), *v, -10.0, 10.0);
        }
        for (i, v) in c.lidar_from_camera_rpy_deg.iter().enumerate() {
            self.range(
                &format!("sensors.camera.lidar_from_camera_rpy_deg[{i}]"),
                *v,
                -180.0,
                180.0,
            );
        }
        self.range("sensors.camera.sun_elevation_deg", c.sun_elevation_deg, 0.0, 90.0);
        self.range("sensors.camera.sun_azimuth_deg", c.sun_azimuth_deg, -360.0, 360.0);
        self.range("sensors.camera.exposure_ev", c.exposure_ev, -4.0, 4.0);
        self.range("sensors.camera.exposure_jitter_ev", c.exposure_jitter_ev, 0.0, 3.0);
        self.range("sensors.camera.white_balance_jitter", c.white_balance_jitter, 0.0, 0.5);
        self.range("sensors.camera.shot_noise", c.shot_noise, 0.0, 0.2);
        self.range("sensors.camera.read_noise", c.read_noise, 0.0, 0.1);
        self.range("sensors.camera.blur_px", c.blur_px, 0.0, 3.0);
        self.range("sensors.camera.vignetting", c.vignetting, 0.0, 0.9);
    }

    fn weather(&mut self, w: &WeatherSpec) {
        self.range("weather.overcast", w.overcast, 0.0, 1.0);
        self.range("weather.wetness", w.wetness, 0.0, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_defaults() {
        let s = Scenario::from_toml_str("", "x.toml", "x").expect("empty is valid");
        assert_eq!(s.name, "x");
        assert_eq!(s.spec.world, WorldSpec::default());
    }

    #[test]
    fn unknown_field_names_file_and_field() {
        let e = Scenario::from_toml_str("[world.vegetation]\ntree_densty_per_ha = 3\n", "a.toml", "a")
            .expect_err("typo must fail");
        let msg = e.to_string();
        assert!(msg.contains("a.toml"), "{msg}");
        assert!(msg.contains("world.vegetation"), "{msg}");
        assert!(msg.contains("tree_densty_per_ha"), "{msg}");
    }

    #[test]
    fn out_of_range_names_field_and_value() {
        let e = Scenario::from_toml_str("[world.coverage]\ndirt = 1.5\n", "b.toml", "b").expect_err("range");
        let msg = e.to_string();
        assert!(
            msg.contains("b.toml") && msg.contains("world.coverage.dirt") && msg.contains("1.5"),
            "{msg}"
        );
    }

    #[test]
    fn every_failed_check_is_reported_not_only_the_first() {
        let text = "[world.coverage]\nrubble = -0.5\n[drive]\nspeed_mps = 100.0\n[sensors.camera]\nwidth_px = 2\n";
        let e = Scenario::from_toml_str(text, "m.toml", "m").expect_err("three errors");
        let ScenarioError::Invalid(errors) = &e else {
            panic!("{e}")
        };
        let fields: Vec<&str> = errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(
            fields,
            ["world.coverage.rubble", "drive.speed_mps", "sensors.camera.width_px"]
        );
        assert_eq!(e.to_string().lines().count(), 3, "{e}");
    }

    #[test]
    fn potholes_per_km_out_of_range_names_the_field_and_value() {
        for bad in ["-1.0", "501.0", "nan"] {
            let text = format!("[world.roads]\npotholes_per_km = {bad}\n");
            let msg = Scenario::from_toml_str(&text, "p.toml", "p")
                .expect_err("out of range")
                .to_string();
            assert!(
                msg.contains("p.toml") && msg.contains("world.roads.potholes_per_km"),
                "{msg}"
            );
        }
        Scenario::from_toml_str("[world.roads]\npotholes_per_km = 60.0\n", "p.toml", "p").expect("in range");
    }

    #[test]
    fn a_road_that_does_not_fit_the_world_is_an_error() {
        // Used to pass the checker and panic in the road layout (`f32::clamp` with min > max).
        let e = Scenario::from_toml_str("[world]\nsize_x_m = 12.0\nsize_y_m = 12.0\n", "t.toml", "t")
            .expect_err("12 m is too small for a 4.5 m road");
        let msg = e.to_string();
        assert!(
            msg.contains("world.size_x_m") && msg.contains("needs at least 14 m"),
            "{msg}"
        );
        let ok = "[world]\nsize_x_m = 12.0\nsize_y_m = 12.0\n[world.roads]\nwidth_m = 3.0\n";
        Scenario::from_toml_str(ok, "t.toml", "t").expect("a 3 m road fits in 12 m");
    }

    #[test]
    fn training_worlds_split_the_sequences_and_never_take_the_evaluation_seed() {
        let s = Scenario::from_toml_str(
            "[world]\nseed = 7\n[split]\ntrain_sequences = 5\ntrain_worlds = 3\n",
            "w.toml",
            "w",
        )
        .expect("valid");
        // The unseen evaluation world is seed 8 (world.seed + 1): the training worlds skip it.
        assert_eq!(s.spec.eval_world_spec().seed, 8);
        assert_eq!(s.spec.train_world_seeds(), vec![7, 9, 10]);
        // 5 sequences over 3 worlds: contiguous blocks of 2, 2, 1 (k * 3 / 5).
        let of: Vec<usize> = (0..5).map(|k| s.spec.train_world_of(k)).collect();
        assert_eq!(of, vec![0, 0, 1, 1, 2]);
        // An explicit evaluation seed is skipped too; a reversed evaluation skips none.
        let s = Scenario::from_toml_str(
            "[world]\nseed = 7\n[split]\ntrain_worlds = 3\neval_world_seed = 9\n",
            "w.toml",
            "w",
        )
        .expect("valid");
        assert_eq!(s.spec.train_world_seeds(), vec![7, 8, 10]);
        let s = Scenario::from_toml_str(
            "[world]\nseed = 7\n[split]\ntrain_worlds = 2\neval_world = \"reversed\"\n",
            "w.toml",
            "w",
        )
        .expect("valid");
        assert_eq!(s.spec.train_world_seeds(), vec![7, 8]);
        // The default: one training world, every sequence in it.
        let s = Scenario::embedded_default();
        assert_eq!(s.spec.train_world_seeds(), vec![s.spec.world.seed]);
        assert!((0..s.spec.split.train_sequences).all(|k| s.spec.train_world_of(k) == 0));
        // More worlds than sequences: an error naming the field, its value and the bound.
        let e = Scenario::from_toml_str("[split]\ntrain_sequences = 2\ntrain_worlds = 3\n", "x.toml", "x")
            .expect_err("3 worlds for 2 sequences");
        let msg = e.to_string();
        assert!(
            msg.contains("x.toml") && msg.contains("split.train_worlds") && msg.contains('3') && msg.contains("= 2"),
            "{msg}"
        );
    }

    #[test]
    fn the_validation_world_is_neither_a_training_world_nor_the_evaluation_world() {
        let spec = |toml: &str| Scenario::from_toml_str(toml, "v.toml", "v").map(|s| s.spec);
        // Training world 7, evaluation world 8: validation in 9.
        let s = spec("[world]\nseed = 7\n[split]\nvalidation_sequences = 1\n").expect("valid");
        assert_eq!(s.validation_world_spec().seed, 9);
        // Training worlds 7, 9, 10 (8 is the evaluation world's): validation in 11.
        let s = spec("[world]\nseed = 7\n[split]\ntrain_worlds = 3\nvalidation_sequences = 1\n").expect("valid");
        assert_eq!(s.validation_world_spec().seed, 11);
        // A reversed evaluation takes no seed of its own: validation in 8.
        let s =
            spec("[world]\nseed = 7\n[split]\neval_world = \"reversed\"\nvalidation_sequences = 1\n").expect("valid");
        assert_eq!(s.validation_world_spec().seed, 8);
        // An explicit seed is taken as it is, unless another role has it.
        let s =
            spec("[world]\nseed = 7\n[split]\nvalidation_sequences = 2\nvalidation_world_seed = 40\n").expect("valid");
        assert_eq!(s.validation_world_spec().seed, 40);
        let msg = spec("[world]\nseed = 7\n[split]\nvalidation_sequences = 1\nvalidation_world_seed = 8\n")
            .expect_err("the evaluation world's seed")
            .to_string();
        assert!(
            msg.contains("v.toml") && msg.contains("split.validation_world_seed") && msg.contains('8'),
            "{msg}"
        );
        let msg = spec("[split]\nvalidation_sequences = 17\n")
            .expect_err("too many")
            .to_string();
        assert!(
            msg.contains("split.validation_sequences") && msg.contains("[0, 16]"),
            "{msg}"
        );
        let msg = spec("[drive]\nframes = 50\n[split]\nvalidation_sequences = 1\nvalidation_frames = 60\n")
            .expect_err("longer than the drive")
            .to_string();
        assert!(
            msg.contains("split.validation_frames") && msg.contains("[1, 50]"),
            "{msg}"
        );
    }

    #[test]
    fn the_road_loop_drive_needs_a_loop() {
        let e = Scenario::from_toml_str(
            "[world.roads]\nloops = 0\nbranches = 0\n[world.actors]\nvehicles = 0\n",
            "l.toml",
            "l",
        )
        .expect_err("no loop to drive");
        assert!(e.to_string().contains("drive.path"), "{e}");
    }

    #[test]
    fn one_elevation_override_must_keep_the_ring_order() {
        // The OS1-64's bottom beam is at -16.4 degrees.
        let e = Scenario::from_toml_str("[sensors.lidar]\nelevation_max_deg = -20.0\n", "e.toml", "e")
            .expect_err("top below the preset's bottom");
        assert!(e.to_string().contains("sensors.lidar.elevation_max_deg"), "{e}");
        let e = Scenario::from_toml_str("[sensors.lidar]\nelevation_min_deg = 18.0\n", "e.toml", "e")
            .expect_err("bottom above the preset's top");
        assert!(e.to_string().contains("sensors.lidar.elevation_min_deg"), "{e}");
        Scenario::from_toml_str("[sensors.lidar]\nelevation_max_deg = 10.0\n", "e.toml", "e").expect("valid");
    }

    #[test]
    fn wrong_type_names_field() {
        let e = Scenario::from_toml_str("[drive]\nframes = \"many\"\n", "c.toml", "c").expect_err("type");
        let msg = e.to_string();
        assert!(msg.contains("c.toml") && msg.contains("drive.frames"), "{msg}");
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = Scenario::load(Path::new("/nonexistent/nowhere.toml")).expect_err("missing");
        assert!(e.to_string().contains("/nonexistent/nowhere.toml"), "{e}");
    }

    #[test]
    fn embedded_scenarios_are_valid_and_round_trip() {
        for s in [Scenario::embedded_default(), Scenario::embedded_ci()] {
            let again = Scenario::from_toml_str(&s.to_toml(), "again", "again").expect("round trip");
            assert_eq!(again.spec, s.spec);
        }
    }
}
