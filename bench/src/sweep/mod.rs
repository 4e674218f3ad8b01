//! A grid over scenario fields and run options, each cell a full
//! `run`; one table, a CSV, PNG plots, regression gates. Finished cells (their `cell.json`)
//! are skipped on a re-run.
//!
//! ```toml
//! scenario = "../scenarios/ci.toml" # relative to this file; or "default" / "ci" (embedded)
//! jobs = 1                           # cells in parallel
//! [run]                              # `run`'s options
//! segmenter = "oracle"
//! [[axis]]
//! field = "run.noise"                # `run.*` sets a run option, anything else a scenario field
//! values = [0.1, 0.3]
//! [[axis]]
//! field = "sensors.lidar.beams"
//! values = [16, 32]
//! [gates]
//! min_ufo_miou = 0.05                # against pseudo truth, every cell
//! min_pseudo_accuracy = 0.5          # pseudo-labels against the exact world truth, eval sequences
//! ufo_at_least_lidar_only = true     # mIoU against pseudo truth, every cell
//! ```

pub mod file;
pub mod gates;
pub mod report;

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};

use crate::pipeline;
use crate::pipeline::pseudo::SequenceAudit;
use crate::report::png;
use file::{Cell, MethodScores, PlannedCell, SweepFile};

/// Runs a sweep file: plans and checks every cell, runs the cells not finished before
/// (`jobs` at a time), writes the table, CSV and plots, and applies the gates.
pub fn run(file: &Path, out: Option<PathBuf>, jobs_override: Option<usize>) -> Result<()> {
    let sweep = SweepFile::load(file)?;
    let base = sweep.base_scenario(file)?;
    let cells = sweep.plan(file, &base)?;
    let name = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "sweep".into());
    let out = out.unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{name}")));
    std::fs::create_dir_all(out.join("cells")).with_context(|| format!("creating {}", out.display()))?;
    let jobs = jobs_override.unwrap_or(sweep.jobs).max(1);
    eprintln!(
        "sweep {name}: {} cells, {jobs} at a time, into {}",
        cells.len(),
        out.display()
    );
    // Popped from the back: reversed so that cells start in grid order.
    let queue = Mutex::new(cells.iter().enumerate().rev().collect::<Vec<_>>());
    let done: Mutex<Vec<(usize, Result<Cell>)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                while let Some((k, cell)) = queue.lock().expect("queue").pop() {
                    let result = run_cell(cell, &out.join("cells").join(&cell.id));
                    done.lock().expect("results").push((k, result));
                }
            });
        }
    });
    let mut done = done.into_inner().expect("results");
    done.sort_by_key(|d| d.0);
    let mut results = Vec::new();
    for (k, r) in done {
        results.push(r.with_context(|| format!("sweep cell {}", cells[k].id))?);
    }
    report::report(&sweep, &results, &out)?;
    gates::gates(&sweep.gates, &results)
}

/// Runs one cell into `dir` and writes its `cell.json`, or reads it when it exists.
pub fn run_cell(cell: &PlannedCell, dir: &Path) -> Result<Cell> {
    let path = dir.join("cell.json");
    if let Ok(text) = std::fs::read_to_string(&path) {
        eprintln!("cell {}: finished before, skipped", cell.id);
        return serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()));
    }
    eprintln!("cell {}: running", cell.id);
    let r = pipeline::run::run(&cell.scenario, dir, &cell.options)?;
    let eval: Vec<&SequenceAudit> = r.audit.iter().filter(|a| a.sequence.starts_with("eval")).collect();
    let mean = |f: &dyn Fn(&SequenceAudit) -> Option<f64>| {
        let v: Vec<f64> = eval.iter().filter_map(|a| f(a)).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let result = Cell {
        id: cell.id.clone(),
        values: cell.values.clone(),
        methods: r
            .methods
            .iter()
            .map(|m| MethodScores {
                method: m.method.clone(),
                mean_iou_pseudo: m.pseudo.mean_iou.mean,
                accuracy_pseudo: m.pseudo.accuracy.mean,
                mean_iou_exact: m.exact_observed.mean_iou.mean,
                accuracy_exact: m.exact_observed.accuracy.mean,
                mean_iou_pseudo_std: m.pseudo.mean_iou.std,
                mean_iou_exact_std: m.exact_observed.mean_iou.std,
            })
            .collect(),
        converged: r.converged,
        pseudo_accuracy: mean(&|a| a.audit.accuracy_vs_world),
        pseudo_miou: mean(&|a| a.audit.mean_iou_vs_world),
    };
    png::write_atomic(&path, &serde_json::to_string_pretty(&result)?)?;
    Ok(result)
}
