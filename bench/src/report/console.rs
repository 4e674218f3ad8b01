//! Summaries printed to the terminal.

use std::path::Path;

use sim::Class;

use crate::inspect::scan::ScanSummary;
use crate::inspect::world::WorldSummary;
use crate::pipeline::pseudo::SequenceAudit;
use crate::pipeline::simulate::SimulateSummary;
use crate::report::pct;

pub fn print_audit(results: &[SequenceAudit], out: &Path) {
    println!(
        "{:<10} {:>6} {:>10} {:>10} {:>10} {:>10} {:>13} {:>12} {:>7} {:>8}",
        "sequence",
        "frames",
        "acc/agg %",
        "mIoU/agg",
        "acc/world",
        "mIoU/world",
        "truth classes",
        "agg vs world",
        "AUROC",
        "ref fr/s"
    );
    for r in results {
        let a = &r.audit;
        println!(
            "{:<10} {:>6} {:>10} {:>10} {:>10} {:>10} {:>13} {:>12} {:>7} {:>8.0}",
            r.sequence,
            r.frames,
            pct(a.accuracy_vs_exact_aggregated),
            pct(a.mean_iou_vs_exact_aggregated),
            pct(a.accuracy_vs_world),
            pct(a.mean_iou_vs_world),
            pct(a.mean_iou_vs_world_truth_classes),
            pct(a.mean_iou_exact_aggregated_vs_world),
            a.uncertainty_auroc.map_or("n/a".into(), |v| format!("{v:.3}")),
            r.reference_frames_per_s
        );
    }
    println!("wrote {}/audit.json and per-sequence PNGs", out.display());
}

pub fn print_simulate(s: &SimulateSummary, out: &Path) {
    println!(
        "simulated '{}': {} frames in {:.1} s ({:.1} frames/s: physics + LiDAR + camera + truth + recording; world {:.1} s) on {}",
        s.scenario, s.frames, s.sensing_s, s.frames_per_s, s.world_s, s.adapter
    );
    println!(
        "{:<10} {:<10} {:>7} {:>9} {:>13} {:>7}",
        "sequence", "role", "frames", "path m", "max error m", "wheels"
    );
    for q in &s.sequences {
        println!(
            "{:<10} {:<10} {:>7} {:>9.1} {:>13.2} {:>7}",
            q.name, q.role, q.frames, q.path_length_m, q.max_path_error_m, q.min_wheels_in_contact
        );
    }
    println!("wrote {}/sequences/*.mcap and simulate.json", out.display());
}

/// Prints the summary as a small table.
pub fn print_world(summary: &WorldSummary, out: &Path) {
    println!(
        "world '{}': {} x {} m, {} samples, generated in {:.2} s, fingerprint {}",
        summary.scenario,
        summary.size_m[0],
        summary.size_m[1],
        summary.samples,
        summary.generate_s,
        summary.fingerprint
    );
    println!(
        "height {:.2} .. {:.2} m, roads {:.0} m ({} potholes, {} holding water), {} moving actors",
        summary.height_range_m[0],
        summary.height_range_m[1],
        summary.road_length_m,
        summary.potholes,
        summary.potholes_wet,
        summary.actors
    );
    println!("{:<10} {:>9} {:>9}", "class", "ground %", "top %");
    for class in Class::ALL {
        let g = summary
            .ground_coverage
            .iter()
            .find(|(n, _)| n == class.name())
            .map_or(0.0, |v| v.1);
        let t = summary
            .top_surface_coverage
            .iter()
            .find(|(n, _)| n == class.name())
            .map_or(0.0, |v| v.1);
        println!("{:<10} {:>9.2} {:>9.2}", class.name(), 100.0 * g, 100.0 * t);
    }
    let objects: Vec<String> = summary.objects.iter().map(|(k, n)| format!("{n} {k}")).collect();
    println!("objects: {}", objects.join(", "));
    println!(
        "wrote {}/{{class_map,ground_map,height_map}}.png and world.json",
        out.display()
    );
}

pub fn print_scan(s: &ScanSummary, out: &Path) {
    println!(
        "scan '{}': {} rays, {} returns, LiDAR {:.1} ms, camera {:.1} ms on {}",
        s.scenario, s.rays, s.returns, s.lidar_ms, s.camera_ms, s.camera_adapter
    );
    let per: Vec<String> = s
        .returns_per_class
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(c, n)| format!("{c} {n}"))
        .collect();
    println!("returns by class: {}", per.join(", "));
    println!(
        "wrote {}/{{camera_rgb,camera_label,camera_depth,camera_lidar_overlay,lidar_bev,bev_truth}}.png and scan.json",
        out.display()
    );
}
