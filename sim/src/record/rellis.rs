//! The RELLIS-3D folder layout, both ways: a sequence exported as RELLIS-3D stores it, and such
//! a folder imported into [`Frame`]s, so the pipeline runs on the real dataset as on ours.
//!
//! Layout of one sequence folder: `os1_cloud_node_kitti_bin/NNNNNN.bin` (float32 x, y, z,
//! intensity; all 64 x 2048 rays, zeros for no return, ring = index % beams),
//! `os1_cloud_node_semantickitti_label_id/NNNNNN.label` (uint32 RELLIS-3D ids),
//! `pylon_camera_node/NNNNNN.png` (RGB), `pylon_camera_node_label_id/NNNNNN.png` (8-bit RELLIS-3D
//! ids), `poses.txt` (KITTI: 12 numbers a line, the 3x4 world_from_lidar), `calib.txt` (`P:` the
//! 3x4 K, `Tr:` the 3x4 camera_from_lidar), `camera_info.txt` (`fx fy cx cy`),
//! `transforms.yaml` (the LiDAR-camera transform). RELLIS-3D's own camera files are JPEG with a
//! timestamp in the name; the importer takes any `.png` or `.jpg` in name order.

use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};
use parry3d::math::Pose;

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

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        file: path.display().to_string(),
        source,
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

/// Exports frames into a sequence folder.
pub fn export(dir: &Path, frames: &[Frame]) -> Result<(), RecordError> {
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
        let path = dir.join(IMAGE).join(format!("{name}.png"));
        save_png(&path, |tmp| rgb.save_with_format(tmp, image::ImageFormat::Png))?;
        let ids: Vec<u8> = f.image.label.iter().map(|&c| rellis_id(c) as u8).collect();
        let gray = GrayImage::from_raw(w, h, ids).ok_or_else(|| content(dir, "label size".into()))?;
        let path = dir.join(IMAGE_LABEL).join(format!("{name}.png"));
        save_png(&path, |tmp| gray.save_with_format(tmp, image::ImageFormat::Png))?;
        poses.push_str(&join(&rows_3x4(&f.slam_world_from_lidar)));
        poses.push('\n');
    }
    write_atomic(&dir.join("poses.txt"), poses.as_bytes())?;
    if let Some(f) = frames.first() {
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

/// Imports a sequence folder. `beams` is the LiDAR's ring count (64 for RELLIS-3D's OS1-64);
/// `frame_rate_hz` sets the stamps (RELLIS-3D: 10).
pub fn import(dir: &Path, beams: usize, frame_rate_hz: f64) -> Result<Vec<Frame>, RecordError> {
    if !(1..=u16::MAX as usize).contains(&beams) {
        return Err(content(dir, format!("beams = {beams}: must be in [1, 65535]")));
    }
    if !(frame_rate_hz.is_finite() && frame_rate_hz > 0.0) {
        return Err(content(dir, format!("frame rate {frame_rate_hz} Hz: must be positive")));
    }
    let poses_path = dir.join("poses.txt");
    let poses_text = std::fs::read_to_string(&poses_path).map_err(io(&poses_path))?;
    let poses: Vec<Pose> = poses_text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| numbers::<12>(&poses_path, l).map(|v| from_rows_3x4(&v)))
        .collect::<Result<_, _>>()?;
    let calib_path = dir.join("camera_info.txt");
    let calib_text = std::fs::read_to_string(&calib_path).map_err(io(&calib_path))?;
    let k = numbers::<4>(&calib_path, calib_text.trim())?;
    let tr_path = dir.join("calib.txt");
    let tr_text = std::fs::read_to_string(&tr_path).map_err(io(&tr_path))?;
    let tr_line = tr_text
        .lines()
        .find_map(|l| l.strip_prefix("Tr:"))
        .ok_or_else(|| content(&tr_path, "no 'Tr:' line".into()))?;
    let lidar_from_optical = from_rows_3x4(&numbers::<12>(&tr_path, tr_line)?).inverse();
    let bins = sorted_files(&dir.join(BIN), &["bin"])?;
    let images = sorted_files(&dir.join(IMAGE), &["png", "jpg"])?;
    let label_images = sorted_files(&dir.join(IMAGE_LABEL), &["png"])?;
    if bins.len() != poses.len() || images.len() != bins.len() {
        return Err(content(
            dir,
            format!(
                "{} scans, {} images and {} poses: they must match",
                bins.len(),
                images.len(),
                poses.len()
            ),
        ));
    }
    let mut frames = Vec::with_capacity(bins.len());
    for (i, bin_path) in bins.iter().enumerate() {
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
        let rgb = image::open(&images[i])
            .map_err(|e| content(&images[i], e.to_string()))?
            .to_rgb8();
        let (w, h) = rgb.dimensions();
        let label = match label_images.get(i) {
            Some(p) => {
                let ids = image::open(p).map_err(|e| content(p, e.to_string()))?.to_luma8();
                if ids.dimensions() != (w, h) {
                    let (lw, lh) = ids.dimensions();
                    return Err(content(
                        p,
                        format!(
                            "label image is {lw} x {lh}, its camera image {} {w} x {h}",
                            images[i].display()
                        ),
                    ));
                }
                ids.into_raw()
                    .into_iter()
                    .map(|id| Class::from_rellis_id(id as u32).map_or(UNKNOWN_LABEL, |c| c.index()))
                    .collect()
            }
            None => vec![UNKNOWN_LABEL; w as usize * h as usize],
        };
        let stamp_s = i as f64 / frame_rate_hz;
        frames.push(Frame {
            index: i as u32,
            stamp_s,
            slam_world_from_lidar: poses[i],
            exact_world_from_lidar: None,
            scan: Scan {
                beams,
                columns,
                stamp_s,
                points,
            },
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
    Ok(frames)
}
