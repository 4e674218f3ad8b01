//! A sweep's plan folder: every cell resolved and checked, written so that any process can run
//! any cell from the folder alone (a local thread, a Slurm array task, a Kubernetes pod).
//!
//! ```text
//! DIR/plan.json                          the cells in order (index, id, axis values), axes, gates
//! DIR/cells/ID/sweep-scenario.toml       the cell's scenario, fully resolved
//! DIR/cells/ID/sweep-options.toml        the cell's run options, fully resolved
//! DIR/cells/ID/cell.json                 written (atomically) when the cell has finished
//! DIR/cells/ID/error.txt                 written when the cell failed (removed when it is re-run)
//! DIR/slurm.sbatch, DIR/k8s-indexed-job.yaml, DIR/logs/
//! ```
//!
//! Every path inside the folder is relative to it, so the folder can be moved or mounted
//! elsewhere (a shared volume) between planning and running.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use sim::Scenario;

use crate::options::RunOptions;
use crate::report::png;
use crate::sweep::file::{Gates, PlannedCell, SweepFile, value_text};

/// What `plan.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The sweep's name (the sweep file's stem).
    pub name: String,
    /// The sweep file it was planned from, as given (for the record).
    pub sweep_file: String,
    /// Each axis: its field and its values as text, in the file's order.
    pub axes: Vec<PlanAxis>,
    pub gates: Gates,
    /// The cells in grid order; a cell's index is its position.
    pub cells: Vec<PlanCell>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanAxis {
    pub field: String,
    pub values: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanCell {
    pub id: String,
    /// The cell's value on each axis, as text.
    pub values: Vec<String>,
}

const PLAN: &str = "plan.json";
const SCENARIO: &str = "sweep-scenario.toml";
const OPTIONS: &str = "sweep-options.toml";
/// A finished cell's scores.
pub const CELL: &str = "cell.json";
/// A failed cell's error.
pub const ERROR: &str = "error.txt";

/// The folder of cell `id` in the plan folder `dir`.
pub fn cell_dir(dir: &Path, id: &str) -> PathBuf {
    dir.join("cells").join(id)
}

impl Plan {
    /// Plans the sweep `file` into `dir`: checks every cell (all errors at once), writes
    /// `plan.json` and each cell's resolved scenario and options. A cell whose scenario or options
    /// differ from those of an earlier plan in the same folder loses its earlier result.
    pub fn write(file: &Path, dir: &Path) -> Result<(Plan, Vec<PlannedCell>)> {
        let sweep = SweepFile::load(file)?;
        let base = sweep.base_scenario(file)?;
        let cells = sweep.plan(file, &base)?;
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "sweep".into());
        let plan = Plan {
            name,
            sweep_file: file.display().to_string(),
            axes: sweep
                .axes
                .iter()
                .map(|a| PlanAxis {
                    field: a.field.clone(),
                    values: a.values.iter().map(value_text).collect(),
                })
                .collect(),
            gates: sweep.gates.clone(),
            cells: cells
                .iter()
                .map(|c| PlanCell {
                    id: c.id.clone(),
                    values: c.values.clone(),
                })
                .collect(),
        };
        std::fs::create_dir_all(dir.join("logs")).with_context(|| format!("creating {}", dir.display()))?;
        for cell in &cells {
            let cdir = cell_dir(dir, &cell.id);
            std::fs::create_dir_all(&cdir).with_context(|| format!("creating {}", cdir.display()))?;
            let scenario = cell.scenario.to_toml();
            let options = toml::to_string_pretty(&cell.options).context("run options to TOML")?;
            let changed = [(SCENARIO, &scenario), (OPTIONS, &options)]
                .iter()
                .any(|(f, text)| std::fs::read_to_string(cdir.join(f)).is_ok_and(|old| old != **text));
            if changed && cdir.join(CELL).exists() {
                std::fs::remove_file(cdir.join(CELL))
                    .with_context(|| format!("removing {}", cdir.join(CELL).display()))?;
                eprintln!(
                    "cell {}: its scenario or options changed since it ran; its result is discarded",
                    cell.id
                );
            }
            png::write_atomic(&cdir.join(SCENARIO), &scenario)?;
            png::write_atomic(&cdir.join(OPTIONS), &options)?;
        }
        png::write_atomic(&dir.join(PLAN), &serde_json::to_string_pretty(&plan)?)?;
        Ok((plan, cells))
    }

    /// Reads `DIR/plan.json`.
    pub fn load(dir: &Path) -> Result<Plan> {
        let path = dir.join(PLAN);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {} (not a folder written by `sweep plan`?)", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a sweep plan", path.display()))
    }

    /// Entry `index` of the plan (of the folder `dir`), or an error naming the range.
    pub fn entry(&self, dir: &Path, index: usize) -> Result<&PlanCell> {
        self.cells.get(index).with_context(|| {
            format!(
                "{}: cell index {index} is out of range: the plan has {} cells (0 to {})",
                dir.join(PLAN).display(),
                self.cells.len(),
                self.cells.len().saturating_sub(1)
            )
        })
    }

    /// Cell `index` of the plan, its scenario and options read from the plan folder `dir`.
    pub fn cell(&self, dir: &Path, index: usize) -> Result<PlannedCell> {
        let c = self.entry(dir, index)?;
        let cdir = cell_dir(dir, &c.id);
        let scenario_path = cdir.join(SCENARIO);
        let text =
            std::fs::read_to_string(&scenario_path).with_context(|| format!("reading {}", scenario_path.display()))?;
        let scenario = Scenario::from_toml_str(&text, &scenario_path.display().to_string(), &self.name)?;
        let options_path = cdir.join(OPTIONS);
        let text =
            std::fs::read_to_string(&options_path).with_context(|| format!("reading {}", options_path.display()))?;
        let options: RunOptions = toml::from_str(&text).with_context(|| format!("{}", options_path.display()))?;
        options
            .check()
            .map_err(|e| anyhow::anyhow!("{}: {e}", options_path.display()))?;
        Ok(PlannedCell {
            id: c.id.clone(),
            values: c.values.clone(),
            scenario,
            options,
        })
    }
}

/// The cell index of this process: `--index`, else `$SLURM_ARRAY_TASK_ID` (a Slurm job array),
/// else `$JOB_COMPLETION_INDEX` (a Kubernetes Indexed Job).
pub fn cell_index(given: Option<usize>, env: impl Fn(&str) -> Option<String>) -> Result<usize> {
    if let Some(i) = given {
        return Ok(i);
    }
    for var in ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"] {
        if let Some(v) = env(var) {
            return v
                .trim()
                .parse()
                .map_err(|_| anyhow::anyhow!("${var} = {v:?}: not a cell index (a number from 0)"));
        }
    }
    anyhow::bail!("no cell index: pass --index N, or run as a Slurm array task or a Kubernetes Indexed Job pod")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_index_comes_from_the_flag_then_slurm_then_kubernetes() {
        let none = |_: &str| None;
        assert_eq!(cell_index(Some(4), none).expect("flag"), 4);
        assert!(cell_index(None, none).is_err());
        let slurm = |v: &str| (v == "SLURM_ARRAY_TASK_ID").then(|| "2".to_string());
        assert_eq!(cell_index(None, slurm).expect("slurm"), 2);
        let k8s = |v: &str| (v == "JOB_COMPLETION_INDEX").then(|| "7".to_string());
        assert_eq!(cell_index(None, k8s).expect("k8s"), 7);
        let bad = |_: &str| Some("x1".to_string());
        let err = cell_index(None, bad).expect_err("not a number");
        assert!(err.to_string().contains("SLURM_ARRAY_TASK_ID = \"x1\""), "{err}");
    }

    #[test]
    fn a_planned_cell_reads_back_equal_and_a_changed_cell_loses_its_result() {
        let dir = crate::scratch("plan-roundtrip");
        let file = dir.join("s.toml");
        let sweep = |noise: &str| {
            format!(
                "scenario = \"ci\"\n[run]\nsteps = 3\n[[axis]]\nfield = \"run.noise\"\nvalues = [0.1, 0.3]\n\
                 [[axis]]\nfield = \"world.seed\"\nvalues = [{noise}]\n[gates]\nmin_ufo_miou = 0.1\n"
            )
        };
        std::fs::write(&file, sweep("5")).expect("sweep file");
        let out = dir.join("plan");
        let (plan, cells) = Plan::write(&file, &out).expect("plan");
        assert_eq!(plan, Plan::load(&out).expect("load"));
        assert_eq!(plan.cells.len(), 2);
        assert_eq!(plan.gates.min_ufo_miou, Some(0.1));
        for (k, planned) in cells.iter().enumerate() {
            let read = plan.cell(&out, k).expect("cell");
            assert_eq!(read.scenario.spec, planned.scenario.spec);
            assert_eq!(read.scenario.name, planned.scenario.name);
            assert_eq!(read.options, planned.options);
        }
        let err = plan.cell(&out, 2).expect_err("out of range");
        assert!(err.to_string().contains("the plan has 2 cells"), "{err}");
        // A finished cell survives an identical re-plan, and is discarded when its cell changes.
        let done = cell_dir(&out, &plan.cells[0].id).join(CELL);
        std::fs::write(&done, "{}").expect("cell.json");
        Plan::write(&file, &out).expect("same plan");
        assert!(done.exists(), "same cell, result kept");
        std::fs::write(&file, sweep("6")).expect("sweep file");
        let (plan6, _) = Plan::write(&file, &out).expect("new plan");
        assert_ne!(plan6.cells[0].id, plan.cells[0].id, "the seed is in the id");
        std::fs::write(cell_dir(&out, &plan6.cells[0].id).join(CELL), "{}").expect("cell.json");
        let options = cell_dir(&out, &plan6.cells[0].id).join(OPTIONS);
        std::fs::write(&options, "steps = 4\n").expect("options edited");
        Plan::write(&file, &out).expect("re-plan");
        assert!(
            !cell_dir(&out, &plan6.cells[0].id).join(CELL).exists(),
            "changed cell, result gone"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
