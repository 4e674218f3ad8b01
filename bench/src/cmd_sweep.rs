//! `ufo-bench sweep SWEEP.toml`: a grid over scenario fields and run options, each cell a full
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

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};
use sim::Scenario;

use crate::cmd_train::pct;
use crate::{RunOptions, cmd_run, png};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    scenario: String,
    #[serde(default = "one")]
    jobs: usize,
    #[serde(default)]
    run: RunSpec,
    #[serde(default, rename = "axis")]
    axes: Vec<Axis>,
    #[serde(default)]
    gates: Gates,
}

fn one() -> usize {
    1
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunSpec {
    segmenter: Option<String>,
    noise: Option<f32>,
    seg_steps: Option<usize>,
    epochs: Option<usize>,
    train_stride: Option<usize>,
    eval_stride: Option<usize>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Axis {
    field: String,
    values: Vec<toml::Value>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Gates {
    min_ufo_miou: Option<f64>,
    min_pseudo_accuracy: Option<f64>,
    #[serde(default)]
    ufo_at_least_lidar_only: bool,
}

/// What a finished cell keeps (`cells/ID/cell.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Cell {
    id: String,
    values: Vec<String>,
    /// (method, mIoU vs pseudo, Acc vs pseudo, mIoU vs exact, Acc vs exact)
    methods: Vec<(String, Option<f64>, Option<f64>, Option<f64>, Option<f64>)>,
    /// Pseudo-label accuracy and mIoU against the exact world truth, eval sequences.
    pseudo_accuracy: Option<f64>,
    pseudo_miou: Option<f64>,
}

fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn set_path(root: &mut toml::Value, path: &str, value: toml::Value) -> Result<()> {
    let mut node = root;
    let parts: Vec<&str> = path.split('.').collect();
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

fn run_options(spec: &RunSpec, assignments: &[(&str, &toml::Value)], file: &Path) -> Result<RunOptions> {
    let mut o = RunOptions {
        segmenter: spec.segmenter.clone().unwrap_or_else(|| "network".into()),
        noise: spec.noise.unwrap_or(0.2),
        seg_steps: spec.seg_steps.unwrap_or(300),
        epochs: spec.epochs.unwrap_or(1),
        train_stride: spec.train_stride.unwrap_or(12),
        eval_stride: spec.eval_stride.unwrap_or(3),
    };
    for (field, v) in assignments {
        let bad = || anyhow::anyhow!("{}: axis field `{field}`: value {v} has the wrong type", file.display());
        let int = || v.as_integer().filter(|&i| i >= 1).map(|i| i as usize).ok_or_else(bad);
        match *field {
            "run.segmenter" => o.segmenter = v.as_str().ok_or_else(bad)?.to_string(),
            "run.noise" => {
                o.noise = v
                    .as_float()
                    .or_else(|| v.as_integer().map(|i| i as f64))
                    .ok_or_else(bad)? as f32
            }
            "run.seg_steps" => o.seg_steps = int()?,
            "run.epochs" => o.epochs = int()?,
            "run.train_stride" => o.train_stride = int()?,
            "run.eval_stride" => o.eval_stride = int()?,
            other => anyhow::bail!(
                "{}: axis field `{other}`: not a run option (segmenter, noise, seg_steps, epochs, train_stride, eval_stride)",
                file.display()
            ),
        }
    }
    Ok(o)
}

fn cell_id(axes: &[Axis], idx: &[usize]) -> String {
    axes.iter()
        .zip(idx)
        .map(|(a, &i)| {
            let last = a.field.rsplit('.').next().unwrap_or(&a.field);
            format!("{last}-{}", value_text(&a.values[i]))
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("_")
}

pub fn run(file: &Path, out: Option<PathBuf>, jobs_override: Option<usize>) -> Result<()> {
    let text = std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let sweep: SweepFile = toml::from_str(&text).with_context(|| format!("{}: not a sweep file", file.display()))?;
    anyhow::ensure!(
        sweep.axes.iter().all(|a| !a.values.is_empty()),
        "{}: every [[axis]] needs values",
        file.display()
    );
    let base = match sweep.scenario.as_str() {
        "default" => Scenario::embedded_default(),
        "ci" => Scenario::embedded_ci(),
        path => Scenario::load(&file.parent().unwrap_or(Path::new(".")).join(path))?,
    };
    let name = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "sweep".into());
    let out = out.unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{name}")));
    std::fs::create_dir_all(out.join("cells"))?;
    // The grid, and every cell's scenario and options checked before anything runs.
    let mut grid: Vec<Vec<usize>> = vec![Vec::new()];
    for a in &sweep.axes {
        grid = grid
            .into_iter()
            .flat_map(|g| (0..a.values.len()).map(move |i| [g.clone(), vec![i]].concat()))
            .collect();
    }
    let mut cells = Vec::new();
    for idx in &grid {
        let id = if sweep.axes.is_empty() {
            "base".to_string()
        } else {
            cell_id(&sweep.axes, idx)
        };
        let mut spec = toml::Value::try_from(&base.spec).context("scenario to TOML")?;
        let mut run_assign = Vec::new();
        for (a, &i) in sweep.axes.iter().zip(idx) {
            if a.field.starts_with("run.") {
                run_assign.push((a.field.as_str(), &a.values[i]));
            } else {
                set_path(&mut spec, &a.field, a.values[i].clone()).with_context(|| format!("{}", file.display()))?;
            }
        }
        let origin = format!("{} (cell {id})", file.display());
        let scenario = Scenario::from_toml_str(&toml::to_string(&spec)?, &origin, &format!("{}-{id}", base.name))?;
        let opt = run_options(&sweep.run, &run_assign, file)?;
        let values: Vec<String> = sweep
            .axes
            .iter()
            .zip(idx)
            .map(|(a, &i)| value_text(&a.values[i]))
            .collect();
        cells.push((id, values, scenario, opt));
    }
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
                loop {
                    let Some((k, (id, values, scenario, opt))) = queue.lock().expect("queue").pop() else {
                        break;
                    };
                    let dir = out.join("cells").join(id);
                    let result = (|| -> Result<Cell> {
                        if let Ok(text) = std::fs::read_to_string(dir.join("cell.json")) {
                            eprintln!("cell {id}: finished before, skipped");
                            return Ok(serde_json::from_str(&text)?);
                        }
                        eprintln!("cell {id}: running");
                        let r = cmd_run::run(scenario, &dir, opt)?;
                        let eval: Vec<_> = r.audit.iter().filter(|a| a.sequence.starts_with("eval")).collect();
                        let mean = |f: &dyn Fn(&crate::cmd_pseudo::SequenceAudit) -> Option<f64>| {
                            let v: Vec<f64> = eval.iter().filter_map(|a| f(a)).collect();
                            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                        };
                        let cell = Cell {
                            id: id.clone(),
                            values: values.clone(),
                            methods: r
                                .methods
                                .iter()
                                .map(|m| {
                                    (
                                        m.method.clone(),
                                        m.against_pseudo.mean_iou,
                                        m.against_pseudo.accuracy,
                                        m.against_exact.mean_iou,
                                        m.against_exact.accuracy,
                                    )
                                })
                                .collect(),
                            pseudo_accuracy: mean(&|a| a.audit.accuracy_vs_world),
                            pseudo_miou: mean(&|a| a.audit.mean_iou_vs_world),
                        };
                        png::write_atomic(&dir.join("cell.json"), &serde_json::to_string_pretty(&cell)?)?;
                        Ok(cell)
                    })();
                    done.lock().expect("results").push((k, result));
                }
            });
        }
    });
    let mut done = done.into_inner().expect("results");
    done.sort_by_key(|d| d.0);
    let mut results = Vec::new();
    for (k, r) in done {
        results.push(r.with_context(|| format!("sweep cell {}", cells[k].0))?);
    }
    report(&sweep, &results, &out)?;
    gates(&sweep.gates, &results)
}

fn report(sweep: &SweepFile, cells: &[Cell], out: &Path) -> Result<()> {
    let fields: Vec<&str> = sweep.axes.iter().map(|a| a.field.as_str()).collect();
    let methods: Vec<String> = cells
        .first()
        .map(|c| c.methods.iter().map(|m| m.0.clone()).collect())
        .unwrap_or_default();
    let mut md = format!("| {} |", fields.join(" | "));
    let mut csv = fields.join(",");
    for m in &methods {
        md.push_str(&format!(
            " {m} mIoU pseudo | {m} Acc pseudo | {m} mIoU exact | {m} Acc exact |"
        ));
        csv.push_str(&format!(",{m}_miou_pseudo,{m}_acc_pseudo,{m}_miou_exact,{m}_acc_exact"));
    }
    md.push_str(" pseudo-label Acc | pseudo-label mIoU |\n|");
    csv.push_str(",pseudo_acc,pseudo_miou\n");
    md.push_str(&"---|".repeat(fields.len() + 4 * methods.len() + 2));
    md.push('\n');
    let num = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.4}"));
    for c in cells {
        md.push_str(&format!("| {} |", c.values.join(" | ")));
        csv.push_str(&c.values.join(","));
        for m in &c.methods {
            md.push_str(&format!(" {} | {} | {} | {} |", pct(m.1), pct(m.2), pct(m.3), pct(m.4)));
            csv.push_str(&format!(",{},{},{},{}", num(m.1), num(m.2), num(m.3), num(m.4)));
        }
        md.push_str(&format!(" {} | {} |\n", pct(c.pseudo_accuracy), pct(c.pseudo_miou)));
        csv.push_str(&format!(",{},{}\n", num(c.pseudo_accuracy), num(c.pseudo_miou)));
    }
    println!("{md}");
    png::write_atomic(&out.join("sweep.md"), &md)?;
    png::write_atomic(&out.join("sweep.csv"), &csv)?;
    // One plot per axis and truth: mIoU against the axis value (mean over the other axes), a
    // line per method and one for the pseudo-labels.
    for (ai, axis) in sweep.axes.iter().enumerate() {
        for (truth, pick) in [("pseudo", 1usize), ("exact", 3usize)] {
            let mut lines: Vec<(String, [u8; 3], Vec<Option<f64>>)> = Vec::new();
            let palette = [
                [31, 119, 180],
                [255, 127, 14],
                [44, 160, 44],
                [214, 39, 40],
                [148, 103, 189],
            ];
            for (mi, m) in methods.iter().enumerate() {
                let ys = (0..axis.values.len())
                    .map(|vi| {
                        let v: Vec<f64> = cells
                            .iter()
                            .filter(|c| c.values[ai] == value_text(&axis.values[vi]))
                            .filter_map(|c| c.methods.get(mi).and_then(|x| if pick == 1 { x.1 } else { x.3 }))
                            .collect();
                        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                    })
                    .collect();
                lines.push((format!("{m} mIoU"), palette[mi % palette.len()], ys));
            }
            let ys = (0..axis.values.len())
                .map(|vi| {
                    let v: Vec<f64> = cells
                        .iter()
                        .filter(|c| c.values[ai] == value_text(&axis.values[vi]))
                        .filter_map(|c| c.pseudo_miou)
                        .collect();
                    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                })
                .collect();
            lines.push(("pseudo-labels mIoU (vs exact)".into(), [120, 120, 120], ys));
            let labels: Vec<String> = axis.values.iter().map(value_text).collect();
            let img = plot(&format!("mIoU vs {} truth, by {}", truth, axis.field), &labels, &lines);
            let file = format!("plot_{}_{truth}.png", axis.field.replace('.', "_"));
            png::save_atomic(&img, &out.join(file))?;
        }
    }
    Ok(())
}

/// A line chart written by hand (no plotting crate is needed for this): y from 0 to 1, one
/// x position per axis value, a legend underneath.
fn plot(title: &str, xs: &[String], lines: &[(String, [u8; 3], Vec<Option<f64>>)]) -> RgbImage {
    let (w, h, left, top, plot_w, plot_h) = (640u32, 420u32, 60u32, 30u32, 540u32, 260u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    png::draw_text(&mut img, 10, 8, title, 1, [0, 0, 0]);
    let grey = Rgb([200, 200, 200]);
    for k in 0..=5 {
        let y = top + plot_h - k * plot_h / 5;
        for x in left..left + plot_w {
            img.put_pixel(x, y, grey);
        }
        png::draw_text(
            &mut img,
            10,
            y.saturating_sub(4),
            &format!("{:.1}", k as f64 / 5.0),
            1,
            [0, 0, 0],
        );
    }
    let n = xs.len().max(1);
    let xpos = |i: usize| {
        left + if n == 1 {
            plot_w / 2
        } else {
            i as u32 * plot_w / (n as u32 - 1)
        }
    };
    for (i, x) in xs.iter().enumerate() {
        png::draw_text(&mut img, xpos(i).saturating_sub(8), top + plot_h + 8, x, 1, [0, 0, 0]);
    }
    let ypos = |v: f64| top + plot_h - (v.clamp(0.0, 1.0) * plot_h as f64) as u32;
    for (li, (name, colour, ys)) in lines.iter().enumerate() {
        let pts: Vec<(u32, u32)> = ys
            .iter()
            .enumerate()
            .filter_map(|(i, v)| v.map(|v| (xpos(i), ypos(v))))
            .collect();
        for p in &pts {
            for dx in 0..5 {
                for dy in 0..5 {
                    img.put_pixel(
                        (p.0 + dx).saturating_sub(2).min(w - 1),
                        (p.1 + dy).saturating_sub(2).min(h - 1),
                        Rgb(*colour),
                    );
                }
            }
        }
        for seg in pts.windows(2) {
            let (a, b) = (seg[0], seg[1]);
            let steps = (b.0 as i64 - a.0 as i64)
                .abs()
                .max((b.1 as i64 - a.1 as i64).abs())
                .max(1);
            for s in 0..=steps {
                let x = a.0 as f64 + (b.0 as f64 - a.0 as f64) * s as f64 / steps as f64;
                let y = a.1 as f64 + (b.1 as f64 - a.1 as f64) * s as f64 / steps as f64;
                img.put_pixel(x as u32, y as u32, Rgb(*colour));
                img.put_pixel(x as u32, (y as u32 + 1).min(h - 1), Rgb(*colour));
            }
        }
        let ly = top + plot_h + 30 + li as u32 * 14;
        for x in left..left + 20 {
            img.put_pixel(x, ly + 3, Rgb(*colour));
        }
        png::draw_text(&mut img, left + 26, ly, name, 1, [0, 0, 0]);
    }
    img
}

fn gates(g: &Gates, cells: &[Cell]) -> Result<()> {
    let mut failures = Vec::new();
    for c in cells {
        let method = |name: &str| c.methods.iter().find(|m| m.0 == name);
        if let Some(floor) = g.min_ufo_miou {
            match method("ufo").and_then(|m| m.1) {
                Some(v) if v >= floor => {}
                v => failures.push(format!(
                    "cell {}: UFO mIoU vs pseudo truth {} below the floor {}",
                    c.id,
                    pct(v),
                    pct(Some(floor))
                )),
            }
        }
        if let Some(floor) = g.min_pseudo_accuracy {
            match c.pseudo_accuracy {
                Some(v) if v >= floor => {}
                v => failures.push(format!(
                    "cell {}: pseudo-label accuracy vs exact truth {} below the floor {}",
                    c.id,
                    pct(v),
                    pct(Some(floor))
                )),
            }
        }
        if g.ufo_at_least_lidar_only {
            let (u, l) = (method("ufo").and_then(|m| m.1), method("lidar_only").and_then(|m| m.1));
            if !matches!((u, l), (Some(u), Some(l)) if u >= l) {
                failures.push(format!(
                    "cell {}: UFO mIoU {} below LiDAR-only {}",
                    c.id,
                    pct(u),
                    pct(l)
                ));
            }
        }
    }
    if failures.is_empty() {
        println!("gates: all passed ({} cells)", cells.len());
        Ok(())
    } else {
        anyhow::bail!("gates failed:\n  {}", failures.join("\n  "))
    }
}
