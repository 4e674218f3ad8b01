//! Generate a scenario's world and write PNGs a person can look at.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;
use sim::{Class, ObjectKind, Scenario, World};

use crate::report::png;

/// What `world` reports (also written as `world.json`).
#[derive(Debug, Serialize)]
pub struct WorldSummary {
    pub scenario: String,
    pub size_m: [f32; 2],
    pub cell_size_m: f32,
    pub samples: usize,
    pub fingerprint: String,
    pub generate_s: f64,
    pub height_range_m: [f32; 2],
    /// Fraction of ground samples per material.
    pub ground_coverage: Vec<(String, f64)>,
    /// Fraction of samples per top-surface class (what a BEV map shows).
    pub top_surface_coverage: Vec<(String, f64)>,
    pub objects: Vec<(String, usize)>,
    pub actors: usize,
    pub road_length_m: f32,
    /// Holes carved into the roads, and how many of them hold water.
    pub potholes: usize,
    pub potholes_wet: usize,
}

/// Generates the world, prints a summary, writes PNGs and `world.json` into `out`.
pub fn run(scenario: &Scenario, out: &Path) -> Result<(World, WorldSummary)> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let spec = &scenario.spec.world;
    eprintln!(
        "generating world of scenario '{}' ({} x {} m at {} m cells)...",
        scenario.name, spec.size_x_m, spec.size_y_m, spec.cell_size_m
    );
    let start = Instant::now();
    let world = World::generate(spec);
    let generate_s = start.elapsed().as_secs_f64();
    let summary = summarise(scenario, &world, generate_s);

    let g = world.grid;
    let step = g.nx.max(g.ny).div_ceil(2048);
    let classes = png::grid_image(g.nx, g.ny, step, |i| world.class_map[i].color_rgb8());
    let title = format!(
        "{}: top-surface classes, {} x {} m, north up",
        scenario.name, spec.size_x_m, spec.size_y_m
    );
    png::save_atomic(
        &png::with_legend(&classes, &png::class_legend(), &title),
        &out.join("class_map.png"),
    )?;
    let ground = png::grid_image(g.nx, g.ny, step, |i| world.ground[i].color_rgb8());
    let title = format!("{}: ground materials (objects removed)", scenario.name);
    png::save_atomic(
        &png::with_legend(&ground, &png::class_legend(), &title),
        &out.join("ground_map.png"),
    )?;
    let (shaded, lo, hi) = png::shaded_heights(&world.heights, g.nx, g.ny, g.cell_size_m, step);
    let entries = vec![
        ([90, 120, 70], format!("{lo:.1} m")),
        ([165, 175, 150], format!("{:.1} m", (lo + hi) * 0.5)),
        ([240, 230, 230], format!("{hi:.1} m")),
    ];
    let title = format!("{}: shaded relief, height {lo:.1} .. {hi:.1} m", scenario.name);
    png::save_atomic(
        &png::with_legend(&shaded, &entries, &title),
        &out.join("height_map.png"),
    )?;
    png::write_atomic(&out.join("world.json"), &serde_json::to_string_pretty(&summary)?)?;
    Ok((world, summary))
}

fn summarise(scenario: &Scenario, world: &World, generate_s: f64) -> WorldSummary {
    let spec = &scenario.spec.world;
    let mut top = [0usize; Class::COUNT];
    for c in &world.class_map {
        top[c.index() as usize] += 1;
    }
    let n = world.class_map.len() as f64;
    let ground = world.ground_coverage();
    let kinds = [
        ObjectKind::Tree,
        ObjectKind::Bush,
        ObjectKind::Rock,
        ObjectKind::Log,
        ObjectKind::Pole,
        ObjectKind::Fence,
        ObjectKind::Building,
    ];
    let (lo, hi) = world
        .heights
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &h| (a.min(h), b.max(h)));
    WorldSummary {
        scenario: scenario.name.clone(),
        size_m: [spec.size_x_m, spec.size_y_m],
        cell_size_m: spec.cell_size_m,
        samples: world.grid.len(),
        fingerprint: format!("{:016x}", world.fingerprint()),
        generate_s,
        height_range_m: [lo, hi],
        ground_coverage: Class::ALL
            .iter()
            .map(|c| (c.name().to_string(), ground[c.index() as usize]))
            .filter(|(_, f)| *f > 0.0)
            .collect(),
        top_surface_coverage: Class::ALL
            .iter()
            .map(|c| (c.name().to_string(), top[c.index() as usize] as f64 / n))
            .filter(|(_, f)| *f > 0.0)
            .collect(),
        objects: kinds
            .iter()
            .map(|k| {
                (
                    k.name().to_string(),
                    world.objects.iter().filter(|o| o.kind == *k).count(),
                )
            })
            .collect(),
        actors: world.actors.len(),
        road_length_m: world.roads.iter().map(|r| r.length_m()).sum(),
        potholes: world.potholes.len(),
        potholes_wet: world.potholes.iter().filter(|h| holds_water(world, h)).count(),
    }
}

/// Whether a pothole has water in it: a puddle sample inside its rim.
fn holds_water(world: &World, hole: &sim::world::pothole::Pothole) -> bool {
    let g = world.grid;
    hole.footprint(&g).is_some_and(|(xs, ys)| {
        ys.into_iter().any(|iy| {
            xs.clone()
                .any(|ix| world.ground[g.index(ix, iy)] == Class::Puddle && hole.depth_at(g.position(ix, iy)) > 0.0)
        })
    })
}

/// Writes the world as a PLY mesh (see [`sim::world::mesh`]); returns the face count.
pub fn save_mesh(scenario: &Scenario, world: &World, path: &Path, time_s: f64, tolerance_m: f32) -> Result<usize> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mesh = world.triangle_mesh(time_s, tolerance_m);
    let comments = vec![
        format!(
            "ufo-bench world mesh: scenario '{}', world seed {}, actors at t = {time_s} s",
            scenario.name, scenario.spec.world.seed
        ),
        "frame: world, metres, z up; terrain exact (full resolution), curved primitives tessellated".into(),
        format!("tolerance_m {tolerance_m}: every curved face within this of its true surface"),
        format!(
            "face class: {} (index into this list); instance 0: terrain",
            Class::ALL.map(|c| c.name()).join(" ")
        ),
    ];
    mesh.save_ply(path, &comments)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(mesh.faces())
}
