//! A grid over scenario fields and run options, each cell a full `run`; one table, a CSV, PNG
//! plots, regression gates. Three steps, one code path whoever runs the cells:
//! - `plan` checks every cell and writes them into a folder ([`plan`]), with a Slurm job array
//!   and a Kubernetes Indexed Job over them ([`scheduler`]);
//! - `cell` runs one cell of the folder (a local thread, an array task, a pod) and writes its
//!   `cell.json` atomically, or its `error.txt`; a finished cell is skipped on a re-run;
//! - `merge` builds the table, CSV and plots from the `cell.json` files and applies the gates,
//!   naming the cells missing or failed.
//!
//! `ufo-bench sweep FILE` is plan, every cell here (`jobs` at a time), merge.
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
//! ufo_at_least_lidar_only = true     # mIoU vs pseudo truth, means over seeds: fails where
//!                                    # LiDAR-only leads by more than both stds (one seed: means)
//! ```

pub mod file;
pub mod gates;
pub mod plan;
pub mod report;
pub mod scheduler;

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};

use crate::pipeline;
use crate::pipeline::pseudo::SequenceAudit;
use crate::pipeline::segmenter::SegmentationReport;
use crate::report::png;
use file::{Cell, MethodScores, PlannedCell, SweepFile};
use plan::{CELL, ERROR, Plan, cell_dir};
use scheduler::Resources;

/// The default plan folder of a sweep file: `runs/sweep-NAME`.
pub fn default_dir(file: &Path) -> PathBuf {
    let name = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "sweep".into());
    PathBuf::from("runs").join(format!("sweep-{name}"))
}

/// Plans `file` into `dir` and writes `slurm.sbatch` and `k8s-indexed-job.yaml` beside it.
pub fn plan(file: &Path, dir: &Path, resources: &Resources) -> Result<Plan> {
    let (plan, _) = Plan::write(file, dir)?;
    let abs = std::path::absolute(dir).with_context(|| format!("the absolute path of {}", dir.display()))?;
    let exe = match &resources.exe {
        Some(e) => e.clone(),
        None => std::env::current_exe()
            .context("the path of this ufo-bench (pass --exe)")?
            .display()
            .to_string(),
    };
    png::write_atomic(
        &dir.join("slurm.sbatch"),
        &scheduler::slurm_sbatch(&plan, &abs, &exe, resources),
    )?;
    png::write_atomic(
        &dir.join("k8s-indexed-job.yaml"),
        &scheduler::k8s_indexed_job(&plan, resources),
    )?;
    Ok(plan)
}

/// Runs a sweep file here: plan, the cells not finished before (`jobs` at a time), merge.
pub fn run(file: &Path, out: Option<PathBuf>, jobs_override: Option<usize>) -> Result<()> {
    let jobs = jobs_override.unwrap_or(SweepFile::load(file)?.jobs).max(1);
    let out = out.unwrap_or_else(|| default_dir(file));
    let plan = plan(file, &out, &Resources::default())?;
    eprintln!(
        "sweep {}: {} cells, {jobs} at a time, into {}",
        plan.name,
        plan.cells.len(),
        out.display()
    );
    // Popped from the back: reversed so that cells start in grid order. A failed cell is
    // reported here and by name in the merge.
    let queue = Mutex::new((0..plan.cells.len()).rev().collect::<Vec<_>>());
    std::thread::scope(|s| -> Result<()> {
        for worker in 0..jobs {
            // A cell runs here as it runs in a process of its own (an array task): on a stack
            // the size of a main thread's, not a spawned thread's 2 MiB.
            std::thread::Builder::new()
                .name(format!("sweep-{worker}"))
                .stack_size(CELL_STACK_BYTES)
                .spawn_scoped(s, || {
                    while let Some(k) = queue.lock().unwrap_or_else(|p| p.into_inner()).pop() {
                        if let Err(e) = cell(&out, &plan, k) {
                            eprintln!("cell {}: failed: {e:#}", plan.cells[k].id);
                        }
                    }
                })
                .context("starting a sweep worker thread")?;
        }
        Ok(())
    })?;
    merge(&out)
}

/// The stack of a sweep worker thread: that of a Linux main thread (`ulimit -s`, 8 MiB).
const CELL_STACK_BYTES: usize = 8 << 20;

/// Runs cell `index` of the plan folder `dir` (skipped when its `cell.json` exists). On failure
/// the cell's `error.txt` holds the error and no `cell.json` is written.
pub fn cell(dir: &Path, plan: &Plan, index: usize) -> Result<Cell> {
    let id = &plan.entry(dir, index)?.id;
    let error = cell_dir(dir, id).join(ERROR);
    if error.exists() {
        std::fs::remove_file(&error).with_context(|| format!("removing {}", error.display()))?;
    }
    guarded(|| {
        plan.cell(dir, index)
            .and_then(|planned| run_cell(&planned, &cell_dir(dir, id)))
    })
    .inspect_err(|e| {
        if let Err(w) = png::write_atomic(&error, &format!("{e:#}\n")) {
            eprintln!("cell {id}: could not record its error: {w:#}");
        }
    })
}

/// Runs `f`, a panic in it made an error: a panic is a bug, but it is this cell's, recorded as
/// its failure (the panic hook has printed it), so that the other cells run and the merge names
/// it.
fn guarded<T>(f: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let message = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into());
        Err(anyhow::anyhow!(
            "panicked (a bug of ufo-bench, please report it): {message}"
        ))
    })
}

/// Builds `sweep.md`, `sweep.csv` and the plots from the finished cells of the plan folder `dir`
/// and applies the gates; fails naming every cell that is missing or failed.
pub fn merge(dir: &Path) -> Result<()> {
    let plan = Plan::load(dir)?;
    let mut results = Vec::new();
    let mut missing = Vec::new();
    for (k, c) in plan.cells.iter().enumerate() {
        let cdir = cell_dir(dir, &c.id);
        let path = cdir.join(CELL);
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                let cell: Cell = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
                anyhow::ensure!(
                    cell.id == c.id,
                    "{}: the result of cell `{}`, not of `{}`",
                    path.display(),
                    cell.id,
                    c.id
                );
                results.push(cell);
            }
            Err(_) => match std::fs::read_to_string(cdir.join(ERROR)) {
                Ok(e) => missing.push(format!(
                    "cell {} (index {k}): failed: {}",
                    c.id,
                    e.lines().next().unwrap_or("").trim()
                )),
                Err(_) => missing.push(format!(
                    "cell {} (index {k}): not finished (never run, or still running)",
                    c.id
                )),
            },
        }
    }
    anyhow::ensure!(
        missing.is_empty(),
        "{}: {} of {} cells have no result:\n  {}",
        dir.display(),
        missing.len(),
        plan.cells.len(),
        missing.join("\n  ")
    );
    report::report(&plan.axes, &results, dir)?;
    gates::gates(&plan.gates, &results)
}

/// Runs one cell into `dir` and writes its `cell.json`, or reads it when it exists.
pub fn run_cell(cell: &PlannedCell, dir: &Path) -> Result<Cell> {
    let path = dir.join(CELL);
    if let Ok(text) = std::fs::read_to_string(&path) {
        eprintln!("cell {}: finished before, skipped", cell.id);
        return serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()));
    }
    eprintln!("cell {}: running", cell.id);
    let r = pipeline::run::run(&cell.scenario, dir, &cell.options)?;
    let eval: Vec<&SequenceAudit> = r.audit.iter().filter(|a| a.sequence.starts_with("eval")).collect();
    let segmentation = SegmentationReport::load(&dir.join("pseudo"));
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
                mean_iou_pseudo_truth_classes: m.pseudo.mean_iou_truth_classes.mean,
                mean_iou_exact_truth_classes: m.exact_observed.mean_iou_truth_classes.mean,
            })
            .collect(),
        converged: r.converged,
        pseudo_accuracy: mean(&|a| a.audit.accuracy_vs_world),
        pseudo_miou: mean(&|a| a.audit.mean_iou_vs_world),
        pseudo_miou_truth_classes: mean(&|a| a.audit.mean_iou_vs_world_truth_classes),
        segmentation_miou: segmentation.as_ref().and_then(|s| s.held_out_mean_iou),
        colour_classifier_miou: segmentation.as_ref().and_then(|s| s.colour_classifier_mean_iou),
    };
    png::write_atomic(&path, &serde_json::to_string_pretty(&result)?)?;
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_in_a_cell_becomes_its_error_with_the_message() {
        let text = guarded::<()>(|| panic!("index {} out of range", 7))
            .unwrap_err()
            .to_string();
        assert!(
            text.contains("panicked") && text.contains("index 7 out of range"),
            "{text}"
        );
        let text = guarded::<()>(|| panic!("a literal")).unwrap_err().to_string();
        assert!(text.contains("a literal"), "{text}");
        assert_eq!(guarded(|| Ok(3)).unwrap(), 3);
        assert_eq!(
            guarded::<()>(|| Err(anyhow::anyhow!("plain error")))
                .unwrap_err()
                .to_string(),
            "plain error"
        );
    }

    #[test]
    fn a_failed_cell_leaves_its_error_and_no_result_and_the_merge_names_it() {
        let dir = crate::scratch("sweep-fail");
        let file = dir.join("s.toml");
        std::fs::write(
            &file,
            "scenario = \"ci\"\n[[axis]]\nfield = \"run.noise\"\nvalues = [0.1, 0.3]\n",
        )
        .expect("sweep file");
        let out = dir.join("plan");
        let plan = plan(&file, &out, &Resources::default()).expect("plan");
        assert!(out.join("slurm.sbatch").exists() && out.join("k8s-indexed-job.yaml").exists());
        // Cell 1's options spoilt after planning: it fails before running anything.
        let cdir = cell_dir(&out, &plan.cells[1].id);
        std::fs::write(cdir.join("sweep-options.toml"), "noise = 7.0\n").expect("spoil");
        let err = cell(&out, &plan, 1).expect_err("spoilt options");
        assert!(format!("{err:#}").contains("run.noise = 7"), "{err:#}");
        let recorded = std::fs::read_to_string(cdir.join(ERROR)).expect("error.txt");
        assert!(recorded.contains("run.noise = 7"), "{recorded}");
        assert!(!cdir.join(CELL).exists());
        assert!(cell(&out, &plan, 2).is_err(), "out of range");
        // Cell 0 never ran, cell 1 failed: the merge names both and writes no table.
        let err = merge(&out).expect_err("nothing finished");
        let message = format!("{err:#}");
        assert!(message.contains("2 of 2 cells have no result"), "{message}");
        assert!(
            message.contains(&format!("cell {} (index 0): not finished", plan.cells[0].id)),
            "{message}"
        );
        assert!(
            message.contains(&format!("cell {} (index 1): failed: ", plan.cells[1].id)),
            "{message}"
        );
        assert!(!out.join("sweep.csv").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
