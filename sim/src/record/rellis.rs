//! The RELLIS-3D folder layout, both ways: a sequence exported as RELLIS-3D stores it, and such
//! a folder imported into [`Frame`]s, so the pipeline runs on the real dataset as on ours.
//!
//! Layout of one sequence folder, as the dataset is distributed:
//! - `os1_cloud_node_kitti_bin/NNNNNN.bin`: float32 x, y, z, intensity; all 64 x 2048 rays,
//!   zeros for no return, ring = index % beams;
//! - `os1_cloud_node_semantickitti_label_id/NNNNNN.label`: uint32 RELLIS-3D ids (lower 16 bits);
//! - `pylon_camera_node/frameNNNNNN-SEC_MSEC.jpg`: the camera frame of scan NNNNNN, its stamp in
//!   the name (our own export may also write `.png`, and plain `NNNNNN.png` names are read);
//! - `pylon_camera_node_label_id/frameNNNNNN-SEC_MSEC.png`: 8-bit RELLIS-3D ids, for the frames
//!   that have them (a subset in the dataset), matched to the image by name;
//! - `poses.txt`: KITTI, 12 numbers a line, the 3x4 world_from_lidar of each scan;
//! - calibration: `camera_info.txt` (`fx fy cx cy`) and `transforms.yaml`
//!   (`os1_cloud_node-pylon_camera_node`: `q` and `t`, the pose of the camera in the LiDAR frame),
//!   else `calib.txt` (`P:`/`P0:`/`P2:` the 3x4 K, `Tr:` the 3x4 camera_from_lidar). Each of these
//!   and `poses.txt` is looked up in the sequence folder, then in `../calibration/SEQUENCE/`
//!   (where the dataset's calibration and pose downloads unpack).
//! - `lidar.txt` (ours, absent from the dataset): `beams N`; RELLIS-3D's OS1 has 64.
//!
//! Not read: the camera's distortion (RELLIS-3D's plumb-bob coefficients; the importer takes a
//! pinhole), the PLY clouds and the stereo camera.

use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};
use parry3d::math::{Pose, Rot3, Vector};

use crate::class::{Class, UNKNOWN_LABEL};
use crate::frame::Frame;
use crate::pose::{from_rows_3x4, rows_3x4};
use crate::record::mcap::RecordError;
use crate::sensor::camera::model::CameraModel;
use crate::sensor::camera::render::CameraFrame;
use crate::sensor::lidar::model::{LidarPoint, Scan};

const BIN: &str = "os1_cloud_node_kitti_bin";
const LABEL: &str = "os1_cloud_node_semantickitti_label_id";
const IMAGE: &str = "pylon_camera_node";
const IMAGE_LABEL: &str = "pylon_camera_node_label_id";
const LIDAR_INFO: &str = "lidar.txt";
/// RELLIS-3D's Ouster OS1-64.
pub const RELLIS_BEAMS: usize = 64;
/// RELLIS-3D's scan rate.
pub const RELLIS_RATE_HZ: f64 = 10.0;

/// Whether `dir` is a RELLIS-3D sequence folder (it has the KITTI-format scans).
pub fn is_sequence(dir: &Path) -> bool {
    dir.join(BIN).is_dir()
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |error| RecordError::Io {
        file: path.display().to_string(),
        error,
    }
}

fn content(path: &Path, message: String) -> RecordError {
    RecordError::Content {
        file: path.display().to_string(),
        message,
    }
}

/// Writes a file atomically (temporary name, then rename).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RecordError> {
    crate::fs::write_atomic(path, bytes).map_err(io(path))
}

/// Writes a PNG atomically.
fn save_png(path: &Path, save: impl FnOnce(&Path) -> image::ImageResult<()>) -> Result<(), RecordError> {
    crate::fs::write_atomic_with(path, |tmp| save(tmp).map_err(std::io::Error::other)).map_err(io(path))
}

fn join(values: &[f32]) -> String {
    values.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(" ")
}

/// RELLIS-3D id of a point's class; 0 (void) for no return.
fn rellis_id(class: u8) -> u32 {
    Class::from_index(class).map_or(0, |c| c.default_rellis_id())
}

/// How the exporter stores camera frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraFormat {
    /// Lossless: the import gives the rendered pixels back exactly.
    Png,
    /// As RELLIS-3D distributes its images (quality 95).
    Jpeg,
}

/// The RELLIS-3D name of a camera frame: `frameNNNNNN-SEC_MSEC`.
pub fn camera_stem(index: u32, stamp_s: f64) -> String {
    let ms = (stamp_s.max(0.0) * 1e3).round() as u64;
    format!("frame{index:06}-{}_{:03}", ms / 1000, ms % 1000)
}

/// Exports frames into a sequence folder, camera frames as `format`.
pub fn export(dir: &Path, frames: &[Frame], format: CameraFormat) -> Result<(), RecordError> {
    for sub in [BIN, LABEL, IMAGE, IMAGE_LABEL] {
        std::fs::create_dir_all(dir.join(sub)).map_err(io(&dir.join(sub)))?;
    }
    let mut poses = String::new();
    for f in frames {
        let name = format!("{:06}", f.index);
        let mut bin = Vec::with_capacity(f.scan.points.len() * 16);
        let mut labels = Vec::with_capacity(f.scan.points.len() * 4);
        for p in &f.scan.points {
            for v in [p.x, p.y, p.z, p.intensity] {
                bin.extend_from_slice(&v.to_le_bytes());
            }
            labels.extend_from_slice(&rellis_id(p.class).to_le_bytes());
        }
        write_atomic(&dir.join(BIN).join(format!("{name}.bin")), &bin)?;
        write_atomic(&dir.join(LABEL).join(format!("{name}.label")), &labels)?;
        let (w, h) = (f.image.width, f.image.height);
        let rgb = RgbImage::from_raw(w, h, f.image.rgb.clone()).ok_or_else(|| content(dir, "image size".into()))?;
        let stem = camera_stem(f.index, f.stamp_s);
        match format {
            CameraFormat::Png => {
                let path = dir.join(IMAGE).join(format!("{stem}.png"));
                save_png(&path, |tmp| rgb.save_with_format(tmp, image::ImageFormat::Png))?;
            }
            CameraFormat::Jpeg => {
                let path = dir.join(IMAGE).join(format!("{stem}.jpg"));
                save_png(&path, |tmp| {
                    let file = std::io::BufWriter::new(std::fs::File::create(tmp)?);
                    rgb.write_with_encoder(image::codecs::jpeg::JpegEncoder::new_with_quality(file, 95))
                })?;
            }
        }
        let ids: Vec<u8> = f.image.label.iter().map(|&c| rellis_id(c) as u8).collect();
        let gray = GrayImage::from_raw(w, h, ids).ok_or_else(|| content(dir, "label size".into()))?;
        let path = dir.join(IMAGE_LABEL).join(format!("{stem}.png"));
        save_png(&path, |tmp| gray.save_with_format(tmp, image::ImageFormat::Png))?;
        poses.push_str(&join(&rows_3x4(&f.slam_world_from_lidar)));
        poses.push('\n');
    }
    write_atomic(&dir.join("poses.txt"), poses.as_bytes())?;
    if let Some(f) = frames.first() {
        write_atomic(&dir.join(LIDAR_INFO), format!("beams {}\n", f.scan.beams).as_bytes())?;
        let c = &f.camera;
        let k: Vec<f32> = c.k_3x4().iter().flatten().copied().collect();
        let tr = rows_3x4(&c.lidar_from_optical.inverse());
        write_atomic(
            &dir.join("calib.txt"),
            format!("P: {}\nTr: {}\n", join(&k), join(&tr)).as_bytes(),
        )?;
        write_atomic(
            &dir.join("camera_info.txt"),
            format!("{:e} {:e} {:e} {:e}\n", c.fx_px, c.fy_px, c.cx_px, c.cy_px).as_bytes(),
        )?;
        let (q, t) = (c.lidar_from_optical.rotation, c.lidar_from_optical.translation);
        let yaml = format!(
            "# LiDAR-to-camera transform as in RELLIS-3D's transforms.yaml (pose of the camera optical frame in the LiDAR frame)\nos1_cloud_node-pylon_camera_node:\n  q:\n    w: {:e}\n    x: {:e}\n    y: {:e}\n    z: {:e}\n  t:\n    x: {:e}\n    y: {:e}\n    z: {:e}\nimage_size: [{}, {}]\n",
            q.w, q.x, q.y, q.z, t.x, t.y, t.z, c.width_px, c.height_px
        );
        write_atomic(&dir.join("transforms.yaml"), yaml.as_bytes())?;
    }
    Ok(())
}

/// The `N` whitespace-separated numbers of a line.
fn numbers<const N: usize>(path: &Path, line: &str) -> Result<[f32; N], RecordError> {
    let v: Result<Vec<f32>, _> = line.split_whitespace().map(str::parse::<f32>).collect();
    let v = v.map_err(|e| content(path, format!("'{line}': {e}")))?;
    let n = v.len();
    v.try_into()
        .map_err(|_| content(path, format!("'{line}' has {n} numbers, expected {N}")))
}

fn sorted_files(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>, RecordError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| exts.contains(&e))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// A calibration or pose file of the sequence `dir`: in the folder itself, else in
/// `../calibration/SEQUENCE/` (the dataset's separate downloads).
fn find(dir: &Path, name: &str) -> Option<PathBuf> {
    let here = dir.join(name);
    if here.is_file() {
        return Some(here);
    }
    let seq = dir.file_name()?;
    let there = dir.parent()?.join("calibration").join(seq).join(name);
    there.is_file().then_some(there)
}

fn read_text(path: &Path) -> Result<String, RecordError> {
    std::fs::read_to_string(path).map_err(io(path))
}

/// The scan number and the stamp of a RELLIS-3D file stem: `frame000104-1581624663_149` gives
/// (104, Some(1581624663.149)); `000104` gives (104, None).
pub fn parse_stem(stem: &str) -> Option<(u32, Option<f64>)> {
    let body = stem.strip_prefix("frame").unwrap_or(stem);
    let (number, stamp) = match body.split_once('-') {
        Some((n, s)) => (n, Some(s)),
        None => (body, None),
    };
    if number.is_empty() || !number.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let index: u32 = number.parse().ok()?;
    let stamp = match stamp {
        None => None,
        Some(s) => {
            let (sec, msec) = s.split_once('_')?;
            let digits = |t: &str| !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit());
            if !digits(sec) || !digits(msec) {
                return None;
            }
            Some(sec.parse::<f64>().ok()? + msec.parse::<f64>().ok()? / 10f64.powi(msec.len() as i32))
        }
    };
    Some((index, stamp))
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The 12 numbers of the first line of `calib.txt` that starts with one of `keys`; `missing`
/// says what else was looked for when there is no `calib.txt`.
fn calib_row(dir: &Path, keys: &[&str], missing: &str) -> Result<[f32; 12], RecordError> {
    let path = find(dir, "calib.txt")
        .ok_or_else(|| content(dir, format!("no {missing} nor calib.txt (here or in ../calibration/)")))?;
    let text = read_text(&path)?;
    let line = keys
        .iter()
        .find_map(|key| text.lines().find_map(|l| l.trim().strip_prefix(key)))
        .ok_or_else(|| content(&path, format!("no '{}' line", keys.join("' or '"))))?;
    numbers::<12>(&path, line)
}

/// The pinhole intrinsics `fx fy cx cy`: `camera_info.txt`, else the `P` of `calib.txt`.
fn intrinsics(dir: &Path) -> Result<[f32; 4], RecordError> {
    if let Some(path) = find(dir, "camera_info.txt") {
        let text = read_text(&path)?;
        let line = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        return numbers::<4>(&path, line.trim());
    }
    let p = calib_row(dir, &["P:", "P0:", "P2:"], "camera intrinsics: neither camera_info.txt")?;
    Ok([p[0], p[5], p[2], p[6]])
}

/// The pose of the camera's optical frame in the LiDAR frame: `transforms.yaml`, else the
/// inverse of `calib.txt`'s `Tr` (camera_from_lidar).
fn lidar_from_optical(dir: &Path) -> Result<Pose, RecordError> {
    if let Some(path) = find(dir, "transforms.yaml") {
        return transform_yaml(&path, &read_text(&path)?);
    }
    let tr = calib_row(dir, &["Tr:"], "LiDAR-camera transform: neither transforms.yaml")?;
    Ok(from_rows_3x4(&tr).inverse())
}

/// `os1_cloud_node-pylon_camera_node: {q: {w, x, y, z}, t: {x, y, z}}` of RELLIS-3D's
/// `transforms.yaml`.
fn transform_yaml(path: &Path, text: &str) -> Result<Pose, RecordError> {
    const KEY: &str = "os1_cloud_node-pylon_camera_node";
    let docs = yaml_rust2::YamlLoader::load_from_str(text).map_err(|e| content(path, format!("not YAML: {e}")))?;
    let root = docs.first().ok_or_else(|| content(path, "empty".into()))?;
    let node = &root[KEY];
    let number = |field: &str, v: &yaml_rust2::Yaml| -> Result<f32, RecordError> {
        v.as_f64()
            .or_else(|| v.as_i64().map(|i| i as f64))
            .filter(|x| x.is_finite())
            .map(|x| x as f32)
            .ok_or_else(|| content(path, format!("field `{KEY}.{field}`: expected a number, found {v:?}")))
    };
    let (q, t) = (&node["q"], &node["t"]);
    let rotation = Rot3::from_xyzw(
        number("q.x", &q["x"])?,
        number("q.y", &q["y"])?,
        number("q.z", &q["z"])?,
        number("q.w", &q["w"])?,
    );
    if rotation.length() <= 0.5 {
        // The components are finite (above), so is the length.
        return Err(content(path, format!("field `{KEY}.q`: not a rotation quaternion")));
    }
    let translation = Vector::new(
        number("t.x", &t["x"])?,
        number("t.y", &t["y"])?,
        number("t.z", &t["z"])?,
    );
    Ok(Pose::from_parts(translation, rotation.normalize()))
}

/// Imports a RELLIS-3D sequence folder with the dataset's defaults: 64 beams (or `lidar.txt`'s,
/// which our exporter writes) and 10 Hz.
pub fn import_sequence(dir: &Path) -> Result<Vec<Frame>, RecordError> {
    let beams = match std::fs::read_to_string(dir.join(LIDAR_INFO)) {
        Ok(text) => {
            let path = dir.join(LIDAR_INFO);
            let value = text
                .lines()
                .find_map(|l| l.trim().strip_prefix("beams"))
                .ok_or_else(|| content(&path, "no 'beams N' line".into()))?;
            value
                .trim()
                .parse::<usize>()
                .map_err(|_| content(&path, format!("beams '{}': not a count", value.trim())))?
        }
        Err(_) => RELLIS_BEAMS,
    };
    import(dir, beams, RELLIS_RATE_HZ)
}

/// Imports a sequence folder. `beams` is the LiDAR's ring count (64 for RELLIS-3D's OS1-64);
/// `frame_rate_hz` sets the stamps where the camera file names carry none (RELLIS-3D: 10).
/// Scan NNNNNN pairs with the camera frame `frameNNNNNN-*` (or `NNNNNN.*`); scans without one are
/// left out, and each frame keeps its scan number as its index.
pub fn import(dir: &Path, beams: usize, frame_rate_hz: f64) -> Result<Vec<Frame>, RecordError> {
    if !(1..=u16::MAX as usize).contains(&beams) {
        return Err(content(dir, format!("beams = {beams}: must be in [1, 65535]")));
    }
    if !(frame_rate_hz.is_finite() && frame_rate_hz > 0.0) {
        return Err(content(dir, format!("frame rate {frame_rate_hz} Hz: must be positive")));
    }
    let poses_path = find(dir, "poses.txt").unwrap_or_else(|| dir.join("poses.txt"));
    let poses_text = read_text(&poses_path)?;
    let poses: Vec<Pose> = poses_text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| numbers::<12>(&poses_path, l).map(|v| from_rows_3x4(&v)))
        .collect::<Result<_, _>>()?;
    let k = intrinsics(dir)?;
    let mut lidar_from_optical = lidar_from_optical(dir)?;
    // The pipeline's BEV grid lies ahead, along the LiDAR's +x. RELLIS-3D's OS1 frame has its x
    // pointing backward (the camera looks along its -x): such a frame is turned half a turn about
    // z, points, poses and calibration alike, so that +x is where the camera looks.
    let turn = (lidar_from_optical.rotation * Vector::Z).x < 0.0;
    let half_turn = Pose::from_parts(Vector::ZERO, Rot3::from_rotation_z(std::f32::consts::PI));
    if turn {
        lidar_from_optical = half_turn.inverse() * lidar_from_optical;
    }
    let bins = sorted_files(&dir.join(BIN), &["bin"])?;
    if bins.len() != poses.len() {
        return Err(content(
            &poses_path,
            format!(
                "{} poses for {} scans in {BIN}: they must match",
                poses.len(),
                bins.len()
            ),
        ));
    }
    // Camera frames by scan number, with their stamps.
    let mut images: std::collections::BTreeMap<u32, (PathBuf, Option<f64>)> = Default::default();
    for path in sorted_files(&dir.join(IMAGE), &["png", "jpg", "jpeg"])? {
        let Some((n, stamp)) = parse_stem(&stem(&path)) else {
            return Err(content(
                &path,
                "camera frame name is neither frameNNNNNN-SEC_MSEC nor NNNNNN".into(),
            ));
        };
        if let Some((other, _)) = images.insert(n, (path.clone(), stamp)) {
            return Err(content(
                &path,
                format!("a second camera frame for scan {n} (also {})", other.display()),
            ));
        }
    }
    let mut frames = Vec::with_capacity(bins.len());
    for (i, bin_path) in bins.iter().enumerate() {
        let number = parse_stem(&stem(bin_path))
            .map(|(n, _)| n)
            .ok_or_else(|| content(bin_path, "scan name is not NNNNNN.bin".into()))?;
        let Some((image_path, stamp)) = images.get(&number) else {
            continue;
        };
        let mut scan = read_scan(dir, bin_path, beams, frame_rate_hz)?;
        if turn {
            for p in &mut scan.points {
                (p.x, p.y) = (-p.x, -p.y);
            }
        }
        let rgb = image::open(image_path)
            .map_err(|e| content(image_path, e.to_string()))?
            .to_rgb8();
        let (w, h) = rgb.dimensions();
        let label_path = dir.join(IMAGE_LABEL).join(format!("{}.png", stem(image_path)));
        let label = if label_path.is_file() {
            let ids = image::open(&label_path)
                .map_err(|e| content(&label_path, e.to_string()))?
                .to_luma8();
            if ids.dimensions() != (w, h) {
                let (lw, lh) = ids.dimensions();
                return Err(content(
                    &label_path,
                    format!(
                        "label image is {lw} x {lh}, its camera image {} {w} x {h}",
                        image_path.display()
                    ),
                ));
            }
            ids.into_raw()
                .into_iter()
                .map(|id| Class::from_rellis_id(id as u32).map_or(UNKNOWN_LABEL, |c| c.index()))
                .collect()
        } else {
            vec![UNKNOWN_LABEL; w as usize * h as usize]
        };
        let stamp_s = stamp.unwrap_or(number as f64 / frame_rate_hz);
        frames.push(Frame {
            index: number,
            stamp_s,
            slam_world_from_lidar: if turn { poses[i] * half_turn } else { poses[i] },
            exact_world_from_lidar: None,
            scan: Scan { stamp_s, ..scan },
            image: CameraFrame {
                width: w,
                height: h,
                rgb: rgb.into_raw(),
                label,
                depth_m: Vec::new(),
            },
            camera: CameraModel {
                width_px: w,
                height_px: h,
                fx_px: k[0],
                fy_px: k[1],
                cx_px: k[2],
                cy_px: k[3],
                lidar_from_optical,
            },
            bev_truth: None,
        });
    }
    if frames.is_empty() && !bins.is_empty() {
        return Err(content(
            &dir.join(IMAGE),
            format!("none of the {} scans has a camera frame", bins.len()),
        ));
    }
    if frames.is_empty() {
        return Err(content(&dir.join(BIN), "no scans".into()));
    }
    Ok(frames)
}

/// One scan and its point labels (`.label` beside, where present).
fn read_scan(dir: &Path, bin_path: &Path, beams: usize, frame_rate_hz: f64) -> Result<Scan, RecordError> {
    let bytes = std::fs::read(bin_path).map_err(io(bin_path))?;
    if bytes.len() % 16 != 0 || (bytes.len() / 16) % beams != 0 {
        return Err(content(
            bin_path,
            format!(
                "{} bytes is not a whole number of {beams}-ring columns of 16-byte points",
                bytes.len()
            ),
        ));
    }
    let label_path = dir
        .join(LABEL)
        .join(bin_path.with_extension("label").file_name().unwrap_or_default());
    let labels: Option<Vec<u32>> = std::fs::read(&label_path).ok().map(|b| {
        b.chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]) & 0xffff)
            .collect()
    });
    let n = bytes.len() / 16;
    let columns = n / beams;
    if columns > u16::MAX as usize + 1 {
        return Err(content(bin_path, format!("{columns} columns: at most 65536")));
    }
    if let Some(l) = &labels
        && l.len() != n
    {
        return Err(content(&label_path, format!("{} labels for {n} points", l.len())));
    }
    let f = |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let points = (0..n)
        .map(|k| {
            let (x, y, z, intensity) = (f(16 * k), f(16 * k + 4), f(16 * k + 8), f(16 * k + 12));
            let range_m = (x * x + y * y + z * z).sqrt();
            let class = if range_m == 0.0 {
                UNKNOWN_LABEL
            } else {
                labels
                    .as_ref()
                    .and_then(|l| l.get(k))
                    .and_then(|&id| Class::from_rellis_id(id))
                    .map_or(UNKNOWN_LABEL, |c| c.index())
            };
            LidarPoint {
                x,
                y,
                z,
                intensity,
                range_m,
                ring: (k % beams) as u16,
                column: (k / beams) as u16,
                time_offset_s: (k / beams) as f32 / (columns as f32 * frame_rate_hz as f32),
                class,
                instance_id: 0,
            }
        })
        .collect();
    Ok(Scan {
        beams,
        columns,
        stamp_s: 0.0,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rellis_names_give_the_scan_number_and_the_stamp() {
        assert_eq!(
            parse_stem("frame000104-1581624663_149"),
            Some((104, Some(1581624663.149)))
        );
        assert_eq!(parse_stem("000104"), Some((104, None)));
        assert_eq!(parse_stem("frame000002-0_050"), Some((2, Some(0.05))));
        for bad in [
            "frame",
            "frameabc-1_2",
            "frame000001-1",
            "frame000001-1_x",
            "x000001",
            "",
        ] {
            assert_eq!(parse_stem(bad), None, "{bad}");
        }
        assert_eq!(camera_stem(104, 1581624663.149), "frame000104-1581624663_149");
        assert_eq!(camera_stem(3, 0.3), "frame000003-0_300");
        assert_eq!(parse_stem(&camera_stem(7, 12.345)), Some((7, Some(12.345))));
    }

    #[test]
    fn the_datasets_transform_file_is_the_camera_pose_in_the_lidar_frame() {
        // RELLIS-3D's own example (utils/example/transforms.yaml).
        let text = "os1_cloud_node-pylon_camera_node:\n  q:\n    w: 0.49757205900281865\n    x: -0.5191354403519034\n    y: -0.49750025670087406\n    z: 0.48519473951486275\n  t:\n    x: -0.362996576109623\n    y: 0.060237225768389635\n    z: -0.18926884540339461\n";
        let pose = transform_yaml(Path::new("transforms.yaml"), text).expect("parses");
        assert!((pose.translation - Vector::new(-0.362_996_6, 0.060_237_2, -0.189_268_8)).length() < 1e-6);
        // The optical z axis (the view direction) points along the OS1's -x: its x points
        // backward, which is why the importer turns such frames.
        let forward = pose.rotation * Vector::Z;
        assert!(forward.x < -0.99, "{forward:?}");
        let missing =
            transform_yaml(Path::new("t.yaml"), "os1_cloud_node-pylon_camera_node:\n  q: {w: 1}\n").expect_err("no x");
        assert!(missing.to_string().contains("q.x"), "{missing}");
    }
}
