//! One LiDAR scan and one camera frame from a pose on the road, written as
//! images a person can check by eye.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use serde::Serialize;
use sim::parry3d::math::Pose;
use sim::sensor::camera::{Exposure, Look};
use sim::sensor::lidar::scan::{cast_hits, cast_scan, class_histogram};
use sim::{CameraModel, CameraRenderer, Class, LidarModel, Scan, Scenario, World};

use crate::report::{npy, png};

/// What `scan` reports (also `scan.json`).
#[derive(Debug, Serialize)]
pub struct ScanSummary {
    pub scenario: String,
    pub rays: usize,
    pub returns: usize,
    pub returns_per_class: Vec<(String, usize)>,
    pub lidar_ms: f64,
    /// Mean of 10 frames after a warm-up frame.
    pub camera_ms: f64,
    /// Triangles drawn in the last frame (terrain and actors, static objects).
    pub camera_triangles: [usize; 2],
    pub camera_adapter: String,
    pub lidar_pose_xyz_m: [f32; 3],
}

/// Optional arrays `scan` also writes (see the command's help).
#[derive(Debug, Default)]
pub struct Export {
    pub rays: Option<PathBuf>,
    pub hits: Option<PathBuf>,
}

pub fn run(scenario: &Scenario, out: &Path, s_m: f32, export: &Export) -> Result<ScanSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let spec = &scenario.spec;
    eprintln!("generating world of scenario '{}'...", scenario.name);
    let world = World::generate(&spec.world);
    anyhow::ensure!(
        !world.roads.is_empty(),
        "{}: scan needs a road to stand on (world.roads.loops >= 1)",
        scenario.origin
    );
    let lidar = LidarModel::from_spec(&spec.sensors.lidar, spec.drive.frame_rate_hz).with_wetness(spec.weather.wetness);
    let camera = CameraModel::from_spec(&spec.sensors.camera);
    let k = (s_m.max(0.0) / sim::world::road::ROAD_SAMPLE_M) as usize;
    let pose = world
        .pose_on_road(k, lidar.base_from_lidar.translation.z)
        .context("scan needs a road")?;

    let start = Instant::now();
    let scan = cast_scan(&world, &lidar, &|_| pose, 0.0, spec.world.seed);
    let lidar_ms = start.elapsed().as_secs_f64() * 1e3;
    write_arrays(&world, &lidar, &pose, export)?;
    let mut renderer = CameraRenderer::new(&world, &camera, &Look::from_spec(spec))?;
    let exposure = Exposure::for_sequence(spec, 0);
    let mut frame = renderer.render(&world, &pose, 0.0, &exposure, spec.world.seed)?; // warm-up (shader compilation)
    let start = Instant::now();
    for _ in 0..10 {
        frame = renderer.render(&world, &pose, 0.0, &exposure, spec.world.seed)?;
    }
    let camera_ms = start.elapsed().as_secs_f64() * 1e3 / 10.0;

    let (w, h) = (frame.width, frame.height);
    let rgb = RgbImage::from_raw(w, h, frame.rgb.clone()).context("rgb size")?;
    png::save_atomic(&rgb, &out.join("camera_rgb.png"))?;
    let label = RgbImage::from_fn(w, h, |x, y| {
        Rgb(Class::from_index(frame.label[(y * w + x) as usize]).map_or([255, 255, 255], |c| c.color_rgb8()))
    });
    png::save_atomic(
        &png::with_legend(&label, &png::class_legend(), "exact label image"),
        &out.join("camera_label.png"),
    )?;
    let max_depth = 80.0f32;
    let depth = RgbImage::from_fn(w, h, |x, y| {
        let d = frame.depth_m[(y * w + x) as usize];
        if d <= 0.0 {
            return Rgb([255, 255, 255]);
        }
        let t = (d / max_depth).clamp(0.0, 1.0);
        Rgb(png::turbo(t))
    });
    png::save_atomic(
        &png::with_legend(
            &depth,
            &[
                (png::turbo(0.0), "0 m".into()),
                (png::turbo(0.5), "40 m".into()),
                (png::turbo(1.0), ">= 80 m".into()),
                ([255, 255, 255], "sky".into()),
            ],
            "depth along the optical axis",
        ),
        &out.join("camera_depth.png"),
    )?;
    // The scan projected into the camera, over the RGB, coloured by exact class.
    let mut overlay = rgb.clone();
    for p in scan.returns() {
        if let Some((u, v, _)) = camera.project(p.position()) {
            let c = Class::from_index(p.class).map_or([255, 255, 255], |c| c.color_rgb8());
            overlay.put_pixel(u as u32, v as u32, Rgb(c));
        }
    }
    png::save_atomic(&overlay, &out.join("camera_lidar_overlay.png"))?;
    png::save_atomic(
        &png::with_legend(
            &bev_points(&scan, 60.0, 8),
            &png::class_legend(),
            "LiDAR returns from above, by exact class (forward up, 60 m)",
        ),
        &out.join("lidar_bev.png"),
    )?;

    // The exact BEV truth of this pose on the scenario's pipeline grid, forward up.
    let grid = sim::BevGrid::for_preset(spec.pipeline.preset);
    let truth = sim::bev::rasterize_truth(&world, &pose, 0.0, &grid);
    let (rows, cols) = (grid.rows() as u32, grid.cols() as u32);
    let bev = RgbImage::from_fn(cols, rows, |x, y| {
        let label = truth[((rows - 1 - y) * cols + (cols - 1 - x)) as usize];
        Rgb(Class::from_index(label).map_or([255, 255, 255], |c| c.color_rgb8()))
    });
    let scale = (512 / rows.max(1)).max(1);
    let bev = image::imageops::resize(&bev, cols * scale, rows * scale, image::imageops::FilterType::Nearest);
    let title = format!("exact BEV truth, {} m cells, x forward (up), y left", grid.cell_size_m);
    png::save_atomic(
        &png::with_legend(&bev, &png::class_legend(), &title),
        &out.join("bev_truth.png"),
    )?;

    let hist = class_histogram(&scan);
    let summary = ScanSummary {
        scenario: scenario.name.clone(),
        rays: scan.points.len(),
        returns: scan.returns().count(),
        returns_per_class: Class::ALL
            .iter()
            .map(|c| (c.name().to_string(), hist[c.index() as usize]))
            .collect(),
        lidar_ms,
        camera_ms,
        camera_triangles: [renderer.stats().dynamic_triangles, renderer.stats().static_triangles],
        camera_adapter: renderer.adapter_name().to_string(),
        lidar_pose_xyz_m: pose.translation.to_array(),
    };
    png::write_atomic(&out.join("scan.json"), &serde_json::to_string_pretty(&summary)?)?;
    Ok(summary)
}

/// The rays of a scan from a still pose, and their geometric hits, as `.npy` files.
fn write_arrays(world: &World, lidar: &LidarModel, pose: &Pose, export: &Export) -> Result<()> {
    let parent = |p: &Path| -> Result<()> {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        Ok(())
    };
    if let Some(path) = &export.rays {
        parent(path)?;
        let mut data = Vec::with_capacity(lidar.rays() * 7);
        for column in 0..lidar.columns {
            for ring in 0..lidar.beams {
                let d = pose.rotation * lidar.ray_dir(ring, column);
                data.extend_from_slice(&pose.translation.to_array());
                data.extend_from_slice(&d.to_array());
                data.push(lidar.max_range_m);
            }
        }
        npy::save(path, &npy::f32_array(&[lidar.rays(), 7], &data))?;
    }
    if let Some(path) = &export.hits {
        parent(path)?;
        let hits = cast_hits(world, lidar, pose, 0.0);
        let fields = [
            npy::Field {
                name: "range_m",
                dtype: "<f4",
                size: 4,
            },
            npy::Field {
                name: "class",
                dtype: "|u1",
                size: 1,
            },
            npy::Field {
                name: "instance",
                dtype: "<u4",
                size: 4,
            },
        ];
        let bytes = npy::record_array(&fields, hits.len(), |i, out| {
            let (range, class, instance) = hits[i].map_or((f32::INFINITY, sim::UNKNOWN_LABEL, 0), |h| {
                (h.distance_m, h.class.index(), h.instance_id)
            });
            out.extend_from_slice(&range.to_le_bytes());
            out.push(class);
            out.extend_from_slice(&instance.to_le_bytes());
        });
        npy::save(path, &bytes)?;
    }
    Ok(())
}

/// Returns seen from above: `range_m` around the sensor, `px_per_m` pixels a metre, forward up.
fn bev_points(scan: &Scan, range_m: f32, px_per_m: u32) -> RgbImage {
    let size = (2.0 * range_m) as u32 * px_per_m;
    let mut img = RgbImage::from_pixel(size, size, Rgb([255, 255, 255]));
    for p in scan.returns() {
        let (col, row) = ((range_m - p.y) * px_per_m as f32, (range_m - p.x) * px_per_m as f32);
        if col >= 0.0 && row >= 0.0 && (col as u32) < size && (row as u32) < size {
            let c = Class::from_index(p.class).map_or([0, 0, 0], |c| {
                if c == Class::Tree {
                    [60, 140, 60]
                } else {
                    c.color_rgb8()
                }
            });
            img.put_pixel(col as u32, row as u32, Rgb(c));
        }
    }
    img
}
