//! The sweep file and its plan: the axes over scenario fields and run options, the gates, and
//! every cell of the grid resolved and checked before anything runs.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use sim::Scenario;

use crate::options::RunOptions;

/// A sweep file as written (`sweeps/*.toml`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// A scenario file relative to the sweep file, or `default` / `ci` (embedded).
    pub scenario: String,
    /// Cells run at once. Default 1.
    #[serde(default = "one")]
    pub jobs: usize,
    /// Run options of every cell (the defaults of `ufo-bench run` where left out).
    #[serde(default)]
    pub run: RunOptions,
    #[serde(default, rename = "axis")]
    pub axes: Vec<Axis>,
    #[serde(default)]
    pub gates: Gates,
}

fn one() -> usize {
    1
}

/// One axis of the grid: a dotted field (`run.*` for a run option, anything else a scenario
/// field) and its values.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    pub field: String,
    pub values: Vec<toml::Value>,
}

/// Regression gates over every cell.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gates {
    /// UFO's mIoU against pseudo truth must reach this.
    pub min_ufo_miou: Option<f64>,
    /// The pseudo-labels' accuracy against the exact world truth (eval sequences) must reach this.
    pub min_pseudo_accuracy: Option<f64>,
    /// UFO's mIoU against pseudo truth must not be below LiDAR-only's.
    #[serde(default)]
    pub ufo_at_least_lidar_only: bool,
}

/// One method's scores in a cell: means over its seeds (exact = the exact world truth on the
/// observed cells), and the spreads of the mIoU.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodScores {
    pub method: String,
    pub mean_iou_pseudo: Option<f64>,
    pub accuracy_pseudo: Option<f64>,
    pub mean_iou_exact: Option<f64>,
    pub accuracy_exact: Option<f64>,
    pub mean_iou_pseudo_std: Option<f64>,
    pub mean_iou_exact_std: Option<f64>,
    /// The means of the mIoU over the truth's classes
    /// ([`ufo::metrics::ConfusionMatrix::mean_iou_truth_classes`]), pseudo and exact; absent
    /// from cells written before it existed.
    #[serde(default)]
    pub mean_iou_pseudo_truth_classes: Option<f64>,
    #[serde(default)]
    pub mean_iou_exact_truth_classes: Option<f64>,
}

/// What a finished cell keeps (`cells/ID/cell.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    pub id: String,
    /// The cell's value on each axis, as text.
    pub values: Vec<String>,
    pub methods: Vec<MethodScores>,
    /// Every network's validation loss flattened.
    pub converged: bool,
    /// Pseudo-label accuracy and mIoU against the exact world truth, eval sequences.
    pub pseudo_accuracy: Option<f64>,
    pub pseudo_miou: Option<f64>,
    /// The same mIoU over the classes the world truth has cells of.
    #[serde(default)]
    pub pseudo_miou_truth_classes: Option<f64>,
    /// With the segmentation network: its held-out mIoU on the images and the colour
    /// classifier's (`pseudo/segmentation.json`).
    #[serde(default)]
    pub segmentation_miou: Option<f64>,
    #[serde(default)]
    pub colour_classifier_miou: Option<f64>,
}

impl Cell {
    pub fn method(&self, name: &str) -> Option<&MethodScores> {
        self.methods.iter().find(|m| m.method == name)
    }
}

/// A cell of the grid, resolved and checked.
#[derive(Clone, Debug)]
pub struct PlannedCell {
    pub id: String,
    pub values: Vec<String>,
    pub scenario: Scenario,
    pub options: RunOptions,
}

/// An axis value as text (strings without quotes).
pub fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Sets the dotted `path` of a TOML tree to `value`, creating tables on the way.
pub fn set_path(root: &mut toml::Value, path: &str, value: toml::Value) -> Result<()> {
    let parts: Vec<&str> = path.split('.').collect();
    anyhow::ensure!(parts.iter().all(|p| !p.is_empty()), "axis field `{path}`: empty part");
    let mut node = root;
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .with_context(|| format!("axis field `{path}`: `{}` is not a table", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
    }
    Ok(())
}

/// The run options of a cell: the file's `[run]` with the cell's `run.*` values set, checked.
pub fn run_options(base: &RunOptions, assignments: &[(&str, &toml::Value)]) -> Result<RunOptions> {
    let mut tree = toml::Value::try_from(base).context("run options to TOML")?;
    for (field, v) in assignments {
        let name = field.strip_prefix("run.").unwrap_or(field);
        set_path(&mut tree, name, (*v).clone())?;
    }
    let options: RunOptions = tree.try_into().map_err(|e: toml::de::Error| {
        let fields = assignments
            .iter()
            .map(|(f, v)| format!("{f} = {v}"))
            .collect::<Vec<_>>()
            .join(", ");
        anyhow::anyhow!("{fields}: {}", e.message())
    })?;
    options.check().map_err(anyhow::Error::msg)?;
    Ok(options)
}

/// The folder name of a cell: `LASTFIELD-VALUE` per axis joined by `_`, characters outside
/// `[A-Za-z0-9.-]` replaced by `_`.
pub fn cell_id(axes: &[Axis], idx: &[usize]) -> String {
    if axes.is_empty() {
        return "base".into();
    }
    let safe = |c: char| {
        if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
            c
        } else {
            '_'
        }
    };
    axes.iter()
        .zip(idx)
        .map(|(a, &i)| {
            let last = a.field.rsplit('.').next().unwrap_or(&a.field);
            format!("{last}-{}", value_text(&a.values[i]))
                .chars()
                .map(safe)
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("_")
}

/// Every index combination of the axes, the last axis fastest.
pub fn grid(axes: &[Axis]) -> Vec<Vec<usize>> {
    let mut grid: Vec<Vec<usize>> = vec![Vec::new()];
    for a in axes {
        grid = grid
            .into_iter()
            .flat_map(|g| (0..a.values.len()).map(move |i| [g.clone(), vec![i]].concat()))
            .collect();
    }
    grid
}

impl SweepFile {
    /// Reads a sweep file.
    pub fn load(file: &Path) -> Result<SweepFile> {
        let text = std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let sweep: SweepFile =
            toml::from_str(&text).with_context(|| format!("{}: not a sweep file", file.display()))?;
        for a in &sweep.axes {
            anyhow::ensure!(
                !a.values.is_empty(),
                "{}: axis `{}` has no values",
                file.display(),
                a.field
            );
        }
        anyhow::ensure!(
            sweep.jobs >= 1,
            "{}: field `jobs` = {}: must be >= 1",
            file.display(),
            sweep.jobs
        );
        sweep
            .run
            .check()
            .map_err(|e| anyhow::anyhow!("{}: [run]: {e}", file.display()))?;
        Ok(sweep)
    }

    /// The base scenario of the sweep (`file` is where the sweep was read from).
    pub fn base_scenario(&self, file: &Path) -> Result<Scenario> {
        Ok(match self.scenario.as_str() {
            "default" => Scenario::embedded_default(),
            "ci" => Scenario::embedded_ci(),
            path => Scenario::load(&file.parent().unwrap_or(Path::new(".")).join(path))?,
        })
    }

    /// Every cell, its scenario and options checked; the errors of all cells at once.
    pub fn plan(&self, file: &Path, base: &Scenario) -> Result<Vec<PlannedCell>> {
        let mut cells = Vec::new();
        let mut errors = Vec::new();
        for idx in grid(&self.axes) {
            let id = cell_id(&self.axes, &idx);
            match self.cell(file, base, &id, &idx) {
                Ok(cell) => cells.push(cell),
                Err(e) => errors.push(format!("{}: cell {id}: {e:#}", file.display())),
            }
        }
        let mut ids: Vec<&str> = cells.iter().map(|c| c.id.as_str()).collect();
        ids.sort_unstable();
        for pair in ids.windows(2).filter(|p| p[0] == p[1]) {
            errors.push(format!(
                "{}: two cells share the folder name `{}`: make the axis values differ in [A-Za-z0-9.-]",
                file.display(),
                pair[0]
            ));
        }
        anyhow::ensure!(errors.is_empty(), "{}", errors.join("\n"));
        Ok(cells)
    }

    fn cell(&self, file: &Path, base: &Scenario, id: &str, idx: &[usize]) -> Result<PlannedCell> {
        let mut spec = toml::Value::try_from(&base.spec).context("scenario to TOML")?;
        let mut run_assign = Vec::new();
        for (a, &i) in self.axes.iter().zip(idx) {
            if a.field.starts_with("run.") {
                run_assign.push((a.field.as_str(), &a.values[i]));
            } else {
                set_path(&mut spec, &a.field, a.values[i].clone())?;
            }
        }
        let origin = format!("{} (cell {id})", file.display());
        let scenario = Scenario::from_toml_str(&toml::to_string(&spec)?, &origin, &format!("{}-{id}", base.name))?;
        let options = run_options(&self.run, &run_assign)?;
        let values = self
            .axes
            .iter()
            .zip(idx)
            .map(|(a, &i)| value_text(&a.values[i]))
            .collect();
        Ok(PlannedCell {
            id: id.to_string(),
            values,
            scenario,
            options,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::options::SegmenterKind;

    fn axes(text: &str) -> Vec<Axis> {
        let file: SweepFile = toml::from_str(&format!("scenario = \"ci\"\n{text}")).expect("sweep file");
        file.axes
    }

    #[test]
    fn every_shipped_sweep_plans_into_checked_cells() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sweeps");
        let mut planned = 0;
        for entry in std::fs::read_dir(&dir).expect("sweeps/") {
            let file = entry.expect("entry").path();
            if file.extension().is_some_and(|e| e == "toml") {
                let sweep = SweepFile::load(&file).unwrap_or_else(|e| panic!("{e:#}"));
                let base = sweep.base_scenario(&file).unwrap_or_else(|e| panic!("{e:#}"));
                let cells = sweep.plan(&file, &base).unwrap_or_else(|e| panic!("{e:#}"));
                assert!(!cells.is_empty(), "{}", file.display());
                planned += 1;
            }
        }
        assert!(planned >= 4, "{planned} sweep files");
    }

    #[test]
    fn cell_ids_name_each_axis_and_value() {
        let a = axes(
            "[[axis]]\nfield = \"run.noise\"\nvalues = [0.1, 0.4]\n[[axis]]\nfield = \"sensors.lidar.preset\"\nvalues = [\"os1_64\"]",
        );
        let ids: Vec<String> = grid(&a).iter().map(|i| cell_id(&a, i)).collect();
        assert_eq!(ids, ["noise-0.1_preset-os1_64", "noise-0.4_preset-os1_64"]);
        assert_eq!(cell_id(&[], &[]), "base");
        let odd = axes("[[axis]]\nfield = \"name\"\nvalues = [\"a b/c\"]");
        assert_eq!(cell_id(&odd, &[0]), "name-a_b_c");
    }

    #[test]
    fn cells_sharing_a_folder_name_are_an_error() {
        let sweep: SweepFile =
            toml::from_str("scenario = \"ci\"\n[[axis]]\nfield = \"description\"\nvalues = [\"a b\", \"a_b\"]")
                .expect("sweep file");
        let err = sweep
            .plan(Path::new("s.toml"), &Scenario::embedded_ci())
            .expect_err("same folder");
        assert!(
            err.to_string().contains("share the folder name `description-a_b`"),
            "{err}"
        );
    }

    #[test]
    fn grid_is_the_product_last_axis_fastest() {
        let a = axes("[[axis]]\nfield = \"x\"\nvalues = [1, 2]\n[[axis]]\nfield = \"y\"\nvalues = [1, 2, 3]");
        let g = grid(&a);
        assert_eq!(g.len(), 6);
        assert_eq!(g[0], [0, 0]);
        assert_eq!(g[1], [0, 1]);
        assert_eq!(g[5], [1, 2]);
    }

    #[test]
    fn set_path_creates_tables_and_rejects_non_tables() {
        let mut v: toml::Value = toml::from_str("a = 1\n[b]\nc = 2").expect("toml");
        set_path(&mut v, "b.c", toml::Value::Integer(5)).expect("set");
        set_path(&mut v, "d.e.f", toml::Value::Boolean(true)).expect("new tables");
        assert_eq!(v["b"]["c"].as_integer(), Some(5));
        assert_eq!(v["d"]["e"]["f"].as_bool(), Some(true));
        let err = set_path(&mut v, "a.x", toml::Value::Integer(1)).expect_err("a is an integer");
        assert!(err.to_string().contains("`a` is not a table"), "{err}");
        assert!(set_path(&mut v, "a..b", toml::Value::Integer(1)).is_err());
    }

    #[test]
    fn run_axes_set_typed_options_and_bad_values_are_errors() {
        let base = RunOptions::default();
        let seg = toml::Value::String("oracle".into());
        let noise = toml::Value::Float(0.4);
        let o = run_options(&base, &[("run.segmenter", &seg), ("run.noise", &noise)]).expect("valid");
        assert_eq!(o.segmenter, SegmenterKind::Oracle);
        assert_eq!(o.noise, 0.4);
        let zero = toml::Value::Integer(0);
        assert!(run_options(&base, &[("run.train_stride", &zero)]).is_err(), "stride 0");
        let bad = toml::Value::String("magic".into());
        assert!(run_options(&base, &[("run.segmenter", &bad)]).is_err());
        let unknown = toml::Value::Integer(1);
        let err = run_options(&base, &[("run.epoch", &unknown)]).expect_err("unknown option");
        assert!(format!("{err:#}").contains("run.epoch"), "{err:#}");
    }
}
