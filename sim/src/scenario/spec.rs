//! Scenario files: plain serde data describing a world, a drive, the sensors, the train/eval
//! split and the pipeline preset.
//!
//! A file is parsed into [`ScenarioSpec`] (every field documented with its unit and default,
//! unknown fields rejected), then checked by [`Scenario::from_spec`] (see `scenario_check.rs`).
//! Every section and field may be left out: the defaults below describe the embedded default
//! scenario's world at a smaller size.

use serde::{Deserialize, Serialize};

/// A whole scenario file, as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    /// Short name, used for run folders. Default: the file stem (`"default"` when embedded).
    #[serde(default)]
    pub name: Option<String>,
    /// Free text shown in reports. Default: empty.
    #[serde(default)]
    pub description: String,
    /// The procedural world.
    #[serde(default)]
    pub world: WorldSpec,
    /// The vehicle's drive.
    #[serde(default)]
    pub drive: DriveSpec,
    /// LiDAR and camera.
    #[serde(default)]
    pub sensors: SensorsSpec,
    /// Cloud cover and wet ground: the light the camera sees, the returns the LiDAR loses.
    #[serde(default)]
    pub weather: WeatherSpec,
    /// Sequences for training and evaluation.
    #[serde(default)]
    pub split: SplitSpec,
    /// Which named pipeline configuration the `ufo` crate runs.
    #[serde(default)]
    pub pipeline: PipelineSpec,
}

/// The procedural world: terrain, materials, objects and actors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldSpec {
    /// Seed of every random stream of the world. Default: 1.
    pub seed: u64,
    /// Extent along world x, metres, in [10, 2000]. Default: 200.
    pub size_x_m: f32,
    /// Extent along world y, metres, in [10, 2000]. Default: 200.
    pub size_y_m: f32,
    /// Spacing of the height and material grid, metres, in [0.02, 1]. Default: 0.1.
    pub cell_size_m: f32,
    /// Large-scale relief.
    pub relief: ReliefSpec,
    /// Fractions of the ground area covered by each material.
    pub coverage: CoverageSpec,
    /// The road or trail network.
    pub roads: RoadSpec,
    /// Trees and bushes.
    pub vegetation: VegetationSpec,
    /// Static objects.
    pub objects: ObjectSpec,
    /// Moving actors (the dynamic class).
    pub actors: ActorSpec,
}

impl Default for WorldSpec {
    fn default() -> Self {
        Self {
            seed: 1,
            size_x_m: 200.0,
            size_y_m: 200.0,
            cell_size_m: 0.1,
            relief: ReliefSpec::default(),
            coverage: CoverageSpec::default(),
            roads: RoadSpec::default(),
            vegetation: VegetationSpec::default(),
            objects: ObjectSpec::default(),
            actors: ActorSpec::default(),
        }
    }
}

/// Relief: fractal noise at several scales plus micro-relief by material.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReliefSpec {
    /// Standard deviation of the large-scale relief, metres, in [0, 50]. 0 gives a flat world.
    /// Default: 2.5.
    pub amplitude_m: f32,
    /// Wavelength of the largest relief feature, metres, in [5, 5000]. Default: 80.
    pub wavelength_m: f32,
    /// Octaves of fractal noise (each half the wavelength of the previous), in [1, 10].
    /// Default: 6.
    pub octaves: u32,
    /// Amplitude ratio between successive octaves, in [0, 1). Default: 0.45.
    pub persistence: f32,
    /// Height of the micro-relief by material, metres, in [0, 1].
    pub micro: MicroReliefSpec,
}

impl Default for ReliefSpec {
    fn default() -> Self {
        Self {
            amplitude_m: 2.5,
            wavelength_m: 80.0,
            octaves: 6,
            persistence: 0.45,
            micro: MicroReliefSpec::default(),
        }
    }
}

/// Peak micro-relief per ground material, metres, each in [0, 1]. Micro-relief only raises the
/// ground (it never breaks a puddle's rim).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MicroReliefSpec {
    /// Default: 0.01 (graded road).
    pub road_m: f32,
    /// Default: 0.04.
    pub grass_m: f32,
    /// Default: 0.06 (ruts and clods).
    pub dirt_m: f32,
    /// Default: 0.25 (broken stone).
    pub rubble_m: f32,
    /// Default: 0.05.
    pub void_m: f32,
}

impl Default for MicroReliefSpec {
    fn default() -> Self {
        Self {
            road_m: 0.01,
            grass_m: 0.04,
            dirt_m: 0.06,
            rubble_m: 0.25,
            void_m: 0.05,
        }
    }
}

/// Fractions of the world's ground area, each in [0, 1], that each material covers. Road
/// comes from the road network and grass fills what is left. The sum of these fractions and
/// the road's share must stay below 0.95.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CoverageSpec {
    /// Dirt and mud, including the trail itself and its shoulders. Default: 0.12.
    pub dirt: f32,
    /// Rubble patches. Default: 0.04.
    pub rubble: f32,
    /// Water in local depressions, flat. Default: 0.02.
    pub puddle: f32,
    /// Unlabelled ground clutter (leaf litter, debris): RELLIS-3D's void. Default: 0.005.
    pub void: f32,
}

impl Default for CoverageSpec {
    fn default() -> Self {
        Self {
            dirt: 0.12,
            rubble: 0.04,
            puddle: 0.02,
            void: 0.005,
        }
    }
}

/// What the road network is made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoadKind {
    /// A graded gravel or asphalt road: class `road`.
    Road,
    /// A dirt trail: class `dirt`.
    Trail,
}

/// The road network: closed loops around the world's centre plus branches across them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoadSpec {
    /// `"road"` or `"trail"`. Default: `"road"`.
    pub kind: RoadKind,
    /// Closed loops (the drive follows the first), in [0, 4]. Default: 1.
    pub loops: u32,
    /// Straight-ish branches from the loop out to the world's edge, in [0, 8]. Default: 2.
    pub branches: u32,
    /// Mean loop radius as a fraction of the smaller world extent, in [0.1, 0.45].
    /// Default: 0.33.
    pub loop_radius_frac: f32,
    /// Radial wiggle of the loop as a fraction of its radius, in [0, 0.5]. Default: 0.2.
    pub wiggle: f32,
    /// Width of the driven surface, metres, in [1, 20]. Default: 4.5.
    pub width_m: f32,
    /// Width of the dirt shoulder on each side, metres, in [0, 10]. Default: 1.0.
    pub shoulder_m: f32,
    /// Largest grade along the road (rise over run), in [0.01, 0.5]. Default: 0.12.
    pub max_grade: f32,
    /// Potholes per kilometre of road, in [0, 500]: shallow bowls (2-7 m long, 1.2-3.6 m
    /// wide, 10-25 cm deep) in the driven surface and half the shoulder, holding water where
    /// the grade lets them (part of `coverage.puddle`). Default: 0 (none).
    pub potholes_per_km: f32,
}

impl Default for RoadSpec {
    fn default() -> Self {
        Self {
            kind: RoadKind::Road,
            loops: 1,
            branches: 2,
            loop_radius_frac: 0.33,
            wiggle: 0.2,
            width_m: 4.5,
            shoulder_m: 1.0,
            max_grade: 0.12,
            potholes_per_km: 0.0,
        }
    }
}

/// Trees and bushes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VegetationSpec {
    /// Trees per hectare (10,000 m^2), in [0, 2000]. Default: 30.
    pub tree_density_per_ha: f32,
    /// Bushes per hectare, in [0, 5000]. Default: 80.
    pub bush_density_per_ha: f32,
    /// How strongly trees gather into groves: 0 uniform, 1 only in groves. In [0, 1].
    /// Default: 0.6.
    pub clustering: f32,
    /// Smallest and largest tree height, metres, each in [1, 60]. Default: [5, 16].
    pub tree_height_m: [f32; 2],
    /// Smallest and largest bush height, metres, each in [0.2, 5]. Default: [0.5, 1.8].
    pub bush_height_m: [f32; 2],
    /// Distance kept free from the road's edge, metres, in [0, 50]. Default: 1.5.
    pub road_clearance_m: f32,
}

impl Default for VegetationSpec {
    fn default() -> Self {
        Self {
            tree_density_per_ha: 30.0,
            bush_density_per_ha: 80.0,
            clustering: 0.6,
            tree_height_m: [5.0, 16.0],
            bush_height_m: [0.5, 1.8],
            road_clearance_m: 1.5,
        }
    }
}

/// Static objects (class `static`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectSpec {
    /// Rocks per hectare, in [0, 2000]. Default: 6.
    pub rock_density_per_ha: f32,
    /// Fallen logs per hectare, in [0, 500]. Default: 2.
    pub log_density_per_ha: f32,
    /// Poles along the roads, in [0, 1000]. Default: 12.
    pub poles: u32,
    /// Fence lines, in [0, 200]. Default: 3.
    pub fences: u32,
    /// Buildings (sheds, huts), in [0, 100]. Default: 2.
    pub buildings: u32,
}

impl Default for ObjectSpec {
    fn default() -> Self {
        Self {
            rock_density_per_ha: 6.0,
            log_density_per_ha: 2.0,
            poles: 12,
            fences: 3,
            buildings: 2,
        }
    }
}

/// Moving actors (class `dynamic`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorSpec {
    /// People walking loops near the road, in [0, 200]. Default: 4.
    pub people: u32,
    /// Vehicles driving the road network, in [0, 50]. Default: 2.
    pub vehicles: u32,
    /// Walking speed, metres per second, in [0.1, 5]. Default: 1.4.
    pub person_speed_mps: f32,
    /// Driving speed of other vehicles, metres per second, in [0.5, 30]. Default: 5.
    pub vehicle_speed_mps: f32,
}

impl Default for ActorSpec {
    fn default() -> Self {
        Self {
            people: 4,
            vehicles: 2,
            person_speed_mps: 1.4,
            vehicle_speed_mps: 5.0,
        }
    }
}

/// Which path the ego vehicle follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DrivePath {
    /// The first road loop (sequences start at different points along it).
    RoadLoop,
}

/// The ego vehicle's drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriveSpec {
    /// Path to follow. Default: `"road_loop"`.
    pub path: DrivePath,
    /// Target speed, metres per second, in [0.5, 30]. Default: 5.
    pub speed_mps: f32,
    /// Sensor frame rate, hertz, in [1, 50]. Default: 10 (the OS1-64 spin rate).
    pub frame_rate_hz: f32,
    /// Frames per sequence, in [1, 100000]. Default: 300.
    pub frames: u32,
    /// Physics steps per second, hertz, in [50, 2000]. Default: 200.
    pub physics_rate_hz: f32,
    /// SLAM position drift: a random walk whose spread grows by this many metres per
    /// square-root metre driven, in [0, 0.1]. Default: 0 (exact poses).
    pub pose_drift_m_per_m: f32,
    /// SLAM heading drift: a random walk, degrees per square-root metre driven, in [0, 1].
    /// Default: 0.
    pub yaw_drift_deg_per_m: f32,
}

impl Default for DriveSpec {
    fn default() -> Self {
        Self {
            path: DrivePath::RoadLoop,
            speed_mps: 5.0,
            frame_rate_hz: 10.0,
            frames: 300,
            physics_rate_hz: 200.0,
            pose_drift_m_per_m: 0.0,
            yaw_drift_deg_per_m: 0.0,
        }
    }
}

/// The sensors.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorsSpec {
    /// The spinning LiDAR.
    pub lidar: LidarSpec,
    /// The pinhole camera.
    pub camera: CameraSpec,
}

/// A LiDAR preset by beam count.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LidarPreset {
    /// Ouster OS1-64 as on the RELLIS-3D vehicle: 64 beams, 2048 columns, +17.0 to -16.4 deg.
    Os1_64,
    /// A 16-beam unit (VLP-16-like: +15 to -15 deg, 1800 columns).
    Beams16,
    /// A 32-beam unit (OS1-32-like: +16.6 to -16.6 deg, 2048 columns).
    Beams32,
    /// A 128-beam unit (OS1-128-like: +22.5 to -22.5 deg, 2048 columns).
    Beams128,
}

impl LidarPreset {
    /// The preset's beams, columns and the elevations of its top and bottom beams, degrees.
    pub fn geometry(self) -> (u32, u32, f32, f32) {
        match self {
            LidarPreset::Os1_64 => (64, 2048, 17.0, -16.4),
            LidarPreset::Beams16 => (16, 1800, 15.0, -15.0),
            LidarPreset::Beams32 => (32, 2048, 16.6, -16.6),
            LidarPreset::Beams128 => (128, 2048, 22.5, -22.5),
        }
    }
}

/// The LiDAR: a preset and optional overrides of its parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarSpec {
    /// Default: `"os1_64"`.
    pub preset: LidarPreset,
    /// Beams (rings), in [1, 256]. Default: from the preset.
    pub beams: Option<u32>,
    /// Columns per revolution, in [16, 8192]. Default: from the preset.
    pub columns: Option<u32>,
    /// Highest beam elevation, degrees, in [-90, 90]. Default: from the preset.
    pub elevation_max_deg: Option<f32>,
    /// Lowest beam elevation, degrees, in [-90, 90], below the highest. Default: from the preset.
    pub elevation_min_deg: Option<f32>,
    /// Maximum range, metres, in [1, 500]. Default: 120.
    pub max_range_m: f32,
    /// Standard deviation of the Gaussian range noise, metres, in [0, 1]. Default: 0.01.
    pub range_noise_std_m: f32,
    /// Dropout probability at zero intensity (falls linearly to 0 at intensity
    /// `dropout_intensity_limit`, as CARLA's model), in [0, 1]. Default: 0.45.
    pub dropout_zero_intensity: f32,
    /// Intensity above which no return is dropped, in (0, 1]. Default: 0.3.
    pub dropout_intensity_limit: f32,
    /// Dropout probability of every return regardless of intensity, in [0, 1]. Default: 0.0.
    pub dropout_general: f32,
    /// Position of the LiDAR on the vehicle (base_from_lidar), metres. Default: [0.3, 0, 1.9].
    pub mount_xyz_m: [f32; 3],
}

impl Default for LidarSpec {
    fn default() -> Self {
        Self {
            preset: LidarPreset::Os1_64,
            beams: None,
            columns: None,
            elevation_max_deg: None,
            elevation_min_deg: None,
            max_range_m: 120.0,
            range_noise_std_m: 0.01,
            dropout_zero_intensity: 0.45,
            dropout_intensity_limit: 0.3,
            dropout_general: 0.0,
            mount_xyz_m: [0.3, 0.0, 1.9],
        }
    }
}

/// The pinhole camera. Intrinsics default to RELLIS-3D's (fx 2813.6, fy 2808.3, cx 969.3,
/// cy 624.0 at 1920x1200) scaled to the resolution.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Image width, pixels, in [16, 4096]. Default: 640.
    pub width_px: u32,
    /// Image height, pixels, in [16, 4096]. Default: 400.
    pub height_px: u32,
    /// Focal length along x, pixels, > 0. Default: scaled RELLIS-3D.
    pub fx_px: Option<f32>,
    /// Focal length along y, pixels, > 0. Default: scaled RELLIS-3D.
    pub fy_px: Option<f32>,
    /// Principal point x, pixels, in [0, width]. Default: scaled RELLIS-3D.
    pub cx_px: Option<f32>,
    /// Principal point y, pixels, in [0, height]. Default: scaled RELLIS-3D.
    pub cy_px: Option<f32>,
    /// Camera position in the LiDAR frame (lidar_from_camera), metres. Default: [0.15, 0, -0.25].
    pub lidar_from_camera_xyz_m: [f32; 3],
    /// Camera orientation in the LiDAR frame as roll, pitch, yaw of its body axes (x forward,
    /// y left, z up; the optical frame follows from it), degrees, each in [-180, 180].
    /// Default: [0, 5, 0] (looking forward, slightly down).
    pub lidar_from_camera_rpy_deg: [f32; 3],
    /// Sun elevation above the horizon, degrees, in [0, 90]. Default: 45.
    pub sun_elevation_deg: f32,
    /// Sun azimuth from world x towards world y, degrees, in [-360, 360]. Default: 30.
    pub sun_azimuth_deg: f32,
    /// Shadows cast by the sun (trees, bushes, buildings, every object and actor; a shadow map
    /// over the 120 m square ahead of the camera). Default: true.
    pub shadows: bool,
    /// Exposure of every sequence, stops (EV; +1 doubles the light), in [-4, 4]. Default: 0.
    pub exposure_ev: f32,
    /// Each sequence's exposure departs from `exposure_ev` by a uniform draw in
    /// [-jitter, +jitter] stops (auto-exposure settling differently), in [0, 3]. Default: 0.5.
    pub exposure_jitter_ev: f32,
    /// Each sequence's white balance: the red and blue gains depart from 1 by uniform draws in
    /// [-jitter, +jitter] (green stays 1), in [0, 0.5]. Default: 0.08.
    pub white_balance_jitter: f32,
    /// Shot noise: a pixel of value v in [0, 1] gets Gaussian noise of variance
    /// `shot_noise^2 * v` (photon counting), in [0, 0.2]. Default: 0.03.
    pub shot_noise: f32,
    /// Read noise: Gaussian of this standard deviation on every pixel and channel (in units of
    /// full scale), in [0, 0.1]. Default: 0.01.
    pub read_noise: f32,
    /// Optical blur: the standard deviation of a Gaussian point spread, pixels, in [0, 3].
    /// Default: 0.5.
    pub blur_px: f32,
    /// Lens vignetting: the share of light lost at the image corners (cos^4-like fall-off), in
    /// [0, 0.9]. Default: 0.3.
    pub vignetting: f32,
}

impl Default for CameraSpec {
    fn default() -> Self {
        Self {
            width_px: 640,
            height_px: 400,
            fx_px: None,
            fy_px: None,
            cx_px: None,
            cy_px: None,
            lidar_from_camera_xyz_m: [0.15, 0.0, -0.25],
            lidar_from_camera_rpy_deg: [0.0, 5.0, 0.0],
            sun_elevation_deg: 45.0,
            sun_azimuth_deg: 30.0,
            shadows: true,
            exposure_ev: 0.0,
            exposure_jitter_ev: 0.5,
            white_balance_jitter: 0.08,
            shot_noise: 0.03,
            read_noise: 0.01,
            blur_px: 0.5,
            vignetting: 0.3,
        }
    }
}

/// The weather: sky and ground.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WeatherSpec {
    /// Cloud cover, in [0, 1]: 0 a clear sky (direct sun, hard shadows), 1 overcast (grey sky,
    /// soft light from the whole sky, no shadows). Default: 0.
    pub overcast: f32,
    /// Wet ground after rain, in [0, 1]: soil, road, grass and rubble darken and turn specular
    /// in the camera, and return less of the LiDAR's light (its dropout follows from the
    /// intensity). Default: 0.
    pub wetness: f32,
}

/// Where the evaluation sequences are driven.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalWorld {
    /// A world generated from the same scenario with another seed (`split.eval_world_seed`):
    /// terrain, roads, objects and actors never seen in training.
    Unseen,
    /// The training world, the loop driven the other way round from other start points.
    Reversed,
}

impl EvalWorld {
    pub fn name(self) -> &'static str {
        match self {
            EvalWorld::Unseen => "unseen world",
            EvalWorld::Reversed => "reversed loop of the training world",
        }
    }
}

/// Sequences: as in the paper, several training sequences and distinct evaluation ones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SplitSpec {
    /// Training sequences, in [1, 64]. Default: 4.
    pub train_sequences: u32,
    /// Worlds the training sequences drive in, in [1, `train_sequences`]: the sequences are
    /// split into this many contiguous blocks as even as possible (`train_00`, `train_01` in the
    /// first world, ...), each block's start points spread over its own world's loop. The first
    /// world has `world.seed`, the next ones the following seeds up, skipping the unseen
    /// evaluation world's (`train_world_seeds`). Default: 1.
    pub train_worlds: u32,
    /// Evaluation sequences, in [1, 16]. They drive their loop the other way round, from their
    /// own start points. Default: 1.
    pub eval_sequences: u32,
    /// Where the evaluation sequences drive: `unseen` (another world) or `reversed` (the
    /// training world). Default: unseen.
    pub eval_world: EvalWorld,
    /// Seed of the unseen evaluation world. Default: `world.seed + 1`.
    pub eval_world_seed: Option<u64>,
    /// Validation sequences (`val_00`, ...), in [0, 16], driven forward in a world of their own
    /// (neither a training world nor the evaluation world): the networks' validation loss and
    /// mIoU, which choose the kept weights and say whether training flattened, are then those
    /// of a world the networks never trained on, and every frame of the training sequences
    /// trains. 0: the last 15% of each training sequence is held out instead (frames of a
    /// world the other training sequences drive too). Default: 0.
    pub validation_sequences: u32,
    /// Frames of each validation sequence, in [1, `drive.frames`] (the first ones of its
    /// drive): the validation takes only about 15% as many frames as there are training
    /// frames, so a shorter drive saves its simulation and pseudo-labels. Default:
    /// `drive.frames`.
    pub validation_frames: Option<u32>,
    /// Seed of the validation world. Default: the first seed above `world.seed` that is neither
    /// a training world's nor the evaluation world's.
    pub validation_world_seed: Option<u64>,
}

impl Default for SplitSpec {
    fn default() -> Self {
        Self {
            train_sequences: 4,
            train_worlds: 1,
            eval_sequences: 1,
            eval_world: EvalWorld::Unseen,
            eval_world_seed: None,
            validation_sequences: 0,
            validation_frames: None,
            validation_world_seed: None,
        }
    }
}

impl ScenarioSpec {
    /// The seeds of the training worlds, `split.train_worlds` of them: `world.seed`, then
    /// `world.seed + 1`, `+ 2`, ... skipping the unseen evaluation world's seed, so that no
    /// training world is the evaluation world.
    pub fn train_world_seeds(&self) -> Vec<u64> {
        let eval = match self.split.eval_world {
            EvalWorld::Unseen => Some(self.eval_world_spec().seed),
            EvalWorld::Reversed => None,
        };
        let first = self.world.seed;
        let mut seeds = vec![first];
        let mut next = first;
        while seeds.len() < self.split.train_worlds.max(1) as usize {
            next = next.wrapping_add(1);
            if Some(next) != eval && next != first {
                seeds.push(next);
            }
        }
        seeds
    }

    /// Which training world (an index into `train_world_seeds`) training sequence `k` drives
    /// in: contiguous blocks, as even as possible.
    pub fn train_world_of(&self, k: u32) -> usize {
        let worlds = self.split.train_worlds.clamp(1, self.split.train_sequences.max(1));
        (k as u64 * worlds as u64 / self.split.train_sequences.max(1) as u64) as usize
    }

    /// The world of training seed `seed` (one of `train_world_seeds`).
    pub fn train_world_spec(&self, seed: u64) -> WorldSpec {
        WorldSpec {
            seed,
            ..self.world.clone()
        }
    }

    /// The world the validation sequences drive in: `split.validation_world_seed`, or the
    /// first seed above `world.seed` that no training world and no unseen evaluation world has.
    pub fn validation_world_spec(&self) -> WorldSpec {
        let taken = self.taken_seeds();
        let mut seed = self.world.seed;
        let seed = self.split.validation_world_seed.unwrap_or_else(|| {
            loop {
                seed = seed.wrapping_add(1);
                if !taken.contains(&seed) {
                    break seed;
                }
            }
        });
        WorldSpec {
            seed,
            ..self.world.clone()
        }
    }

    /// The seeds of the training worlds and of the unseen evaluation world.
    pub fn taken_seeds(&self) -> Vec<u64> {
        let mut seeds = self.train_world_seeds();
        if self.split.eval_world == EvalWorld::Unseen {
            seeds.push(self.eval_world_spec().seed);
        }
        seeds
    }

    /// The world the evaluation sequences drive in.
    pub fn eval_world_spec(&self) -> WorldSpec {
        match self.split.eval_world {
            EvalWorld::Reversed => self.world.clone(),
            EvalWorld::Unseen => WorldSpec {
                seed: self.split.eval_world_seed.unwrap_or(self.world.seed.wrapping_add(1)),
                ..self.world.clone()
            },
        }
    }
}

/// A named pipeline configuration; the `ufo` crate maps each to its full network and training
/// settings. The BEV grid of each is fixed here because the exact truth is rasterised on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PipelinePreset {
    /// The paper's: 0.1 m cells, 512 x 512, C = 64.
    Paper,
    /// Scaled for 2 CPU cores: 0.2 m cells, 256 x 256.
    Lean,
    /// Tiny, for tests: 0.4 m cells, 128 x 128.
    Ci,
}

/// Which pipeline configuration runs on this scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSpec {
    /// Default: `"lean"`.
    pub preset: PipelinePreset,
    /// What the height crop (-3, 5) m of the voxels and the pseudo-labels measures heights
    /// from: `"fixed"` (the paper's: z in the LiDAR frame) or `"terrain"` (from the local
    /// ground). Default: `"terrain"`.
    pub height_crop: HeightCrop,
}

impl Default for PipelineSpec {
    fn default() -> Self {
        Self {
            preset: PipelinePreset::Lean,
            height_crop: HeightCrop::Terrain,
        }
    }
}

/// What the height crop measures heights from; see `ufo::crop`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeightCrop {
    /// The paper's: z within the range in the LiDAR frame.
    #[default]
    Fixed,
    /// A point's height is its z above the local ground (the lowest point within 2 m of its
    /// cell) plus -1.9 m (the ground's z on flat terrain for the default 1.9 m mount), so that
    /// the range keeps its meaning: (-3, 5) keeps points from 1.1 m below to 6.9 m above the
    /// ground, and on flat ground under that mount both crops keep the same points.
    Terrain,
}

impl HeightCrop {
    pub fn name(self) -> &'static str {
        match self {
            HeightCrop::Fixed => "fixed",
            HeightCrop::Terrain => "terrain",
        }
    }
}
