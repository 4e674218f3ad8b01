//! End-to-end tests of the pseudo-labels (Eq. 1-4) and their audit.

use parry3d::math::{Pose, Vector};
use sim::drive::routes;
use sim::simulate::Simulator;
use sim::{BevGrid, Class, Frame, SKY_LABEL, Scenario, UNKNOWN_LABEL, World};
use ufo::Segmenter;
use ufo::pseudo::aggregate::{
    LabelledPoints, PseudoConfig, SweepMotion, aggregate, aggregate_all, aggregate_naive, label_points,
    label_points_exact, label_points_exact_deskewed,
};
use ufo::pseudo::audit::Audit;

fn frames(n: u32) -> Vec<Frame> {
    let mut scenario = Scenario::embedded_ci();
    scenario.spec.drive.frames = n;
    let world = World::generate(&scenario.spec.world);
    let mut sim = Simulator::new(&world, &scenario.spec).expect("a graphics adapter");
    let drive = sim.drive(routes(1, 1).0[0], 0);
    (0..drive.frames.len())
        .map(|i| sim.frame(&drive, i, 0).expect("frame"))
        .collect()
}

fn config() -> PseudoConfig {
    PseudoConfig::paper(BevGrid::paper_crop(0.4))
}

#[test]
fn a_hand_built_cell_gives_the_entropy_of_eq_4() {
    // Three grass votes and one dirt vote in one cell of an identity-pose frame.
    let cfg = config();
    let p = Vector::new(10.1, 0.1, -1.5);
    let points = vec![LabelledPoints {
        world: vec![p; 4],
        class: vec![
            Class::Grass.index(),
            Class::Grass.index(),
            Class::Grass.index(),
            Class::Dirt.index(),
        ],
    }];
    let out = aggregate(&cfg, &points, &[Pose::IDENTITY], 0);
    let (r, c) = cfg.grid.cell_of(p.x, p.y).expect("in crop");
    let cell = r * cfg.grid.cols() + c;
    assert_eq!(out.labels[cell], Class::Grass.index());
    let want = -(0.75f64 * (0.75f64 + 1e-6).ln() + 0.25 * (0.25f64 + 1e-6).ln()) / 10f64.ln();
    assert!(
        (out.uncertainty[cell] as f64 - want).abs() < 1e-6,
        "{} vs {want}",
        out.uncertainty[cell]
    );
    // Unanimous votes: u = 0 (to 1e-6); no vote: unknown.
    let points = vec![LabelledPoints {
        world: vec![p; 3],
        class: vec![Class::Road.index(); 3],
    }];
    let out = aggregate(&cfg, &points, &[Pose::IDENTITY], 0);
    assert!(out.uncertainty[cell].abs() < 1e-6);
    assert_eq!(out.labels[0], UNKNOWN_LABEL);
}

#[test]
fn a_single_scan_labels_only_its_own_cells() {
    // Two identity-pose frames: frame 0 has road returns in one cell, frame 1 dirt returns in
    // another. The paper's window gives frame 0 both cells; one scan alone, its own only.
    let cfg = config();
    let (a, b) = (Vector::new(10.1, 0.1, -1.5), Vector::new(20.1, 4.1, -1.5));
    let points = vec![
        LabelledPoints {
            world: vec![a; 2],
            class: vec![Class::Road.index(); 2],
        },
        LabelledPoints {
            world: vec![b; 3],
            class: vec![Class::Dirt.index(); 3],
        },
    ];
    let poses = [Pose::IDENTITY; 2];
    let cell = |p: Vector| {
        let (r, c) = cfg.grid.cell_of(p.x, p.y).expect("in crop");
        r * cfg.grid.cols() + c
    };
    let known = |labels: &[u8]| labels.iter().filter(|&&l| l != UNKNOWN_LABEL).count();
    let window = aggregate(&cfg, &points, &poses, 0);
    assert_eq!(
        (window.labels[cell(a)], window.labels[cell(b)], known(&window.labels)),
        (Class::Road.index(), Class::Dirt.index(), 2)
    );
    let single = aggregate_all(&cfg.single_scan(), &points, &poses);
    assert_eq!(
        (single[0].labels[cell(a)], known(&single[0].labels)),
        (Class::Road.index(), 1)
    );
    assert_eq!(
        (single[1].labels[cell(b)], known(&single[1].labels)),
        (Class::Dirt.index(), 1)
    );
}

#[test]
fn a_moving_actor_leaves_no_trail() {
    // Grass everywhere in every frame; a dynamic point moving 1 m a frame along x.
    let cfg = config();
    let n = 40;
    let points: Vec<LabelledPoints> = (0..n)
        .map(|k| {
            let mut lp = LabelledPoints::default();
            for x in 0..50 {
                lp.world.push(Vector::new(x as f32 + 0.5, 3.3, -1.8));
                lp.class.push(Class::Grass.index());
            }
            lp.world.push(Vector::new(5.0 + k as f32, -4.1, -1.0));
            lp.class.push(Class::Dynamic.index());
            lp
        })
        .collect();
    let poses = vec![Pose::IDENTITY; n];
    let dynamic_cells = |cfg: &PseudoConfig| {
        aggregate(cfg, &points, &poses, 20)
            .labels
            .iter()
            .filter(|&&l| l == Class::Dynamic.index())
            .count()
    };
    assert_eq!(dynamic_cells(&cfg), 3, "the reference scan and its neighbours only");
    let everything = PseudoConfig {
        dynamic_half_window: usize::MAX,
        ..cfg
    };
    assert!(dynamic_cells(&everything) > 30, "without the rule the actor smears");
}

#[test]
fn pseudo_labels_from_the_exact_images_match_the_exact_aggregated_truth_and_noise_hurts() {
    let frames = frames(30);
    // Only points the depth image shows unoccluded: the paper's projection without the cost of
    // occlusion (measured below).
    let cfg = config().with_visibility_filter();
    let poses: Vec<Pose> = frames.iter().map(|f| f.slam_world_from_lidar).collect();
    let exact_points: Vec<LabelledPoints> = frames.iter().map(|f| label_points_exact(f, &cfg)).collect();
    let exact = aggregate_all(&cfg, &exact_points, &poses);
    let accuracy = |segmenter: Segmenter| {
        let pts: Vec<LabelledPoints> = frames
            .iter()
            .map(|f| {
                label_points(
                    f,
                    &cfg,
                    &segmenter.segment(&f.image.label, f.image.width, f.image.height, f.index as u64),
                )
            })
            .collect();
        let pseudo = aggregate_all(&cfg, &pts, &poses);
        let mut audit = Audit::default();
        for (k, p) in pseudo.iter().enumerate() {
            audit.add(p, &exact[k], &frames[k].bev_truth.as_ref().expect("truth").labels);
        }
        audit.report()
    };
    let clean = accuracy(Segmenter::Exact);
    // The label image and the points' own classes disagree only where a point lands on a
    // pixel across a class boundary (the CI camera is 160 x 100, so a pixel is large).
    // Measured 0.991 with the camera exposed as the sweep crosses its axis, 0.956 when it was
    // exposed at the scan's start.
    let agree = clean.accuracy_vs_exact_aggregated.expect("cells");
    eprintln!("exact-image pseudo-labels vs exact aggregated truth: {agree:.4}");
    assert!(agree >= 0.98, "pseudo vs exact aggregated: {agree}");
    // The paper's projection labels occluded points with the occluder's class: worse.
    let paper = config();
    let pts: Vec<LabelledPoints> = frames.iter().map(|f| label_points(f, &paper, &f.image.label)).collect();
    let exact_paper: Vec<LabelledPoints> = frames.iter().map(|f| label_points_exact(f, &paper)).collect();
    let (pseudo, truth) = (
        aggregate_all(&paper, &pts, &poses),
        aggregate_all(&paper, &exact_paper, &poses),
    );
    let mut audit = Audit::default();
    for (k, p) in pseudo.iter().enumerate() {
        audit.add(p, &truth[k], &frames[k].bev_truth.as_ref().expect("truth").labels);
    }
    let unfiltered = audit.report().accuracy_vs_exact_aggregated.expect("cells");
    eprintln!("the paper's projection (occluded points too): {unfiltered:.4}");
    assert!(
        unfiltered < agree,
        "occlusion costs the paper's projection: {unfiltered} vs {agree}"
    );
    for e in &exact {
        assert!(e.uncertainty.iter().all(|&u| (0.0..=1.0).contains(&u)));
        assert!(
            e.labels
                .iter()
                .zip(&e.points)
                .all(|(&l, &n)| (l == UNKNOWN_LABEL) == (n == 0)),
            "unknown exactly where no point fell"
        );
    }
    let (a0, a1, a2) = (
        clean.accuracy_vs_world.expect("a0"),
        accuracy(Segmenter::NoisyOracle { noise: 0.3, seed: 5 })
            .accuracy_vs_world
            .expect("a1"),
        accuracy(Segmenter::NoisyOracle { noise: 0.9, seed: 5 })
            .accuracy_vs_world
            .expect("a2"),
    );
    eprintln!(
        "accuracy vs world: exact {a0:.3} on {} cells, noise 0.3 {a1:.3}, noise 0.9 {a2:.3}",
        clean.cells_vs_world
    );
    assert!(a0 > a1 && a1 > a2, "accuracy must fall as noise rises: {a0} {a1} {a2}");
    // Measured 0.794 on 28,501 cells (0.813 on 26,294 before the camera was synchronised: the
    // returns it then missed were dropped as occluded; of the 2,207 cells they add, 1,253 agree
    // with the world truth, fewer than the rest do).
    assert!(a0 > 0.77, "exact segmentation pseudo-labels vs world truth: {a0}");
}

/// Each return is measured at its own time in the sweep: moved into the world at that time's
/// pose, the exact aggregated truth agrees with the world truth on more cells than with every
/// return at the scan's start pose (on the default scenario 93.3% against 90.8% on `eval_00`).
#[test]
fn deskewed_returns_aggregate_closer_to_the_world_truth() {
    let frames = frames(24);
    let cfg = config();
    let poses: Vec<Pose> = frames.iter().map(|f| f.slam_world_from_lidar).collect();
    let accuracy = |deskew: bool| {
        let points: Vec<LabelledPoints> = (0..frames.len())
            .map(|k| {
                let motion = deskew.then(|| SweepMotion::of(&frames, k).expect("motion"));
                label_points_exact_deskewed(&frames[k], motion.as_ref(), &cfg)
            })
            .collect();
        let exact = aggregate_all(&cfg, &points, &poses);
        let mut audit = Audit::default();
        for (k, e) in exact.iter().enumerate() {
            audit.add(e, e, &frames[k].bev_truth.as_ref().expect("truth").labels);
        }
        audit.report().accuracy_vs_world.expect("cells")
    };
    let (skewed, deskewed) = (accuracy(false), accuracy(true));
    eprintln!("exact aggregated vs world: {skewed:.4} at the scans' start poses, {deskewed:.4} deskewed");
    assert!(deskewed > skewed + 0.005, "{deskewed} vs {skewed}");
}

/// A return is a surface: where the exact label image has the sky (void without depth), its
/// vote is the camera's edge, not the world's. Dropped, the pseudo-labels call far fewer cells
/// void where the world is not (on the default scenario's `eval_00` 238 against 5,516 cells,
/// void IoU 34.5 against 7.7); let vote `void` (the paper's reading), every return that
/// projects into the image votes, sky or not.
#[test]
fn returns_on_the_sky_cast_no_vote() {
    let frames = frames(24);
    let poses: Vec<Pose> = frames.iter().map(|f| f.slam_world_from_lidar).collect();
    let void = Class::Void.index();
    let seg = |f: &Frame| Segmenter::Exact.segment(&f.image.label_with_sky(), f.image.width, f.image.height, 0);
    let on_sky: usize = frames
        .iter()
        .map(|f| {
            label_points(f, &config(), &vec![SKY_LABEL; f.image.label.len()])
                .class
                .len()
        })
        .sum();
    assert!(on_sky > 0, "the test needs returns in the image");
    assert!(
        on_sky
            == frames
                .iter()
                .map(|f| label_points(f, &config(), &seg(f)).class.len())
                .sum::<usize>()
    );
    let skipping = config().with_sky_skipped(true);
    assert!(frames.iter().all(|f| {
        label_points(f, &skipping, &vec![SKY_LABEL; f.image.label.len()])
            .class
            .is_empty()
    }));
    // Cells called void where the world truth is something else.
    let false_void = |cfg: &PseudoConfig| {
        let points: Vec<LabelledPoints> = frames.iter().map(|f| label_points(f, cfg, &seg(f))).collect();
        let pseudo = aggregate_all(cfg, &points, &poses);
        let classes = points.iter().flat_map(|p| &p.class);
        assert!(
            classes.clone().all(|&c| (c as usize) < Class::COUNT),
            "votes in the ten classes"
        );
        pseudo
            .iter()
            .zip(&frames)
            .map(|(p, f)| {
                let truth = &f.bev_truth.as_ref().expect("truth").labels;
                p.labels
                    .iter()
                    .zip(truth)
                    .filter(|&(&l, &t)| l == void && t != void && t != UNKNOWN_LABEL)
                    .count()
            })
            .sum::<usize>()
    };
    let (as_void, skipped) = (false_void(&config()), false_void(&skipping));
    eprintln!("cells called void where the world is not: {as_void} with the sky's votes, {skipped} without");
    assert!(as_void > 0 && skipped * 2 < as_void, "{skipped} vs {as_void}");
}

#[test]
fn fast_aggregation_equals_the_naive_one() {
    let frames = frames(12);
    let cfg = PseudoConfig {
        past: 4,
        future: 6,
        ..config()
    };
    let seg = Segmenter::NoisyOracle { noise: 0.3, seed: 2 };
    let segs: Vec<Vec<u8>> = frames
        .iter()
        .map(|f| seg.segment(&f.image.label, f.image.width, f.image.height, f.index as u64))
        .collect();
    let pts: Vec<LabelledPoints> = frames
        .iter()
        .zip(&segs)
        .map(|(f, s)| label_points(f, &cfg, s))
        .collect();
    let poses: Vec<Pose> = frames.iter().map(|f| f.slam_world_from_lidar).collect();
    let fast = aggregate_all(&cfg, &pts, &poses);
    for t in [0, 5, 11] {
        assert_eq!(fast[t], aggregate_naive(&cfg, &frames, &segs, t), "reference {t}");
    }
}

#[test]
fn with_the_terrain_crop_every_in_view_return_lands_in_a_labelled_cell() {
    // The CI world's relief (1.2 m std-dev) puts 18% of these returns below the paper's floor
    // of z = -3 m (11% of them then land in no labelled cell); heights above the local ground
    // keep them all, in the pseudo-labels as in the voxels.
    use ufo::crop::{HeightCrop, Heights};
    let frames = frames(40);
    let cfg = config().with_crop(HeightCrop::Terrain);
    let fixed = config();
    let exact_points = |c: &PseudoConfig| frames.iter().map(|f| label_points_exact(f, c)).collect::<Vec<_>>();
    let poses: Vec<Pose> = frames.iter().map(|f| f.slam_world_from_lidar).collect();
    let (terrain_labels, fixed_labels) = (
        aggregate_all(&cfg, &exact_points(&cfg), &poses),
        aggregate_all(&fixed, &exact_points(&fixed), &poses),
    );
    let g = cfg.grid;
    let (mut seen, mut covered, mut covered_fixed, mut below_fixed) = (0usize, 0usize, 0usize, 0usize);
    for (k, f) in frames.iter().enumerate() {
        let points: Vec<[f32; 3]> = f.scan.return_positions().collect();
        let heights = Heights::of_points(HeightCrop::Terrain, &g, &points);
        for p in &points {
            let Some((r, c)) = g.cell_of(p[0], p[1]) else { continue };
            // In view, and within reach: up to 1 m under the crop's top above the local ground.
            if f.camera.project(Vector::new(p[0], p[1], p[2])).is_none() || heights.height(*p) > cfg.z_range_m.1 - 1.0 {
                continue;
            }
            seen += 1;
            let cell = r * g.cols() + c;
            covered += (terrain_labels[k].labels[cell] != UNKNOWN_LABEL) as usize;

            covered_fixed += (fixed_labels[k].labels[cell] != UNKNOWN_LABEL) as usize;
            below_fixed += (p[2] < fixed.z_range_m.0) as usize;
        }
    }
    let share = |n: usize| n as f64 / seen.max(1) as f64;
    eprintln!(
        "{seen} in-view returns within reach: labelled cells {:.2}% (terrain crop), {:.2}% (fixed crop); \
         {:.2}% below the fixed floor",
        100.0 * share(covered),
        100.0 * share(covered_fixed),
        100.0 * share(below_fixed)
    );
    assert!(seen > 10_000, "{seen} returns");
    assert!(share(covered) >= 0.995, "terrain crop covers {:.4}", share(covered));
}

/// Eq. 1 on a moving rig: the camera is exposed as the sweep crosses its axis, so the returns
/// of a driving vehicle land on pixels of their own class (the points the depth image shows)
/// and almost none on the sky. Exposed at the scan's start instead (half a turn, 50 ms, of the
/// vehicle's motion between them), the returns miss the edges they were cast at.
#[test]
fn a_moving_rigs_returns_land_on_pixels_of_their_class() {
    let frames = frames(30);
    let (mut projected, mut sky, mut visible, mut agree) = (0usize, 0usize, 0usize, 0usize);
    for f in &frames {
        let img = &f.image;
        for p in f.scan.returns() {
            let Some((u, v, depth)) = f.camera.project(p.position()) else {
                continue;
            };
            projected += 1;
            let i = v as usize * img.width as usize + u as usize;
            let d = img.depth_m[i];
            if d <= 0.0 {
                sky += 1;
            } else if (d - depth).abs() <= 0.03 * depth + 0.05 {
                visible += 1;
                agree += (img.label[i] == p.class) as usize;
            }
        }
    }
    let (sky_share, agreement) = (sky as f64 / projected as f64, agree as f64 / visible as f64);
    eprintln!(
        "moving rig: {sky} of {projected} returns on sky ({sky_share:.4}), {agree} of {visible} visible agree ({agreement:.4})"
    );
    assert!(visible > 5_000, "{visible} visible returns");
    // Measured on this 160 x 100 camera (large pixels): synchronised 0.65% on sky and 99.1%
    // agreeing; exposed at the scan's start 5.7% and 96.1%.
    assert!(sky_share < 0.015, "{sky} of {projected} returns on sky pixels");
    assert!(
        agreement >= 0.985,
        "{agreement:.4} of {visible} visible returns on pixels of their class"
    );
}
