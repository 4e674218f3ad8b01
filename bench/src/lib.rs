//! The harness as a library: the pipeline's stages, sweeps and reports. The `ufo-bench` binary
//! (`main.rs`) parses the command line, calls these and prints.
//!
//! # Layout (the data flow)
//! - [`inspect`]: a scenario's world as PNGs, one scan and one camera frame;
//! - [`pipeline`]: simulate -> segmenter and pseudo-labels -> split (image features) -> train ->
//!   predict and score; [`pipeline::run`] and [`pipeline::ablate`] compose them;
//! - [`sweep`]: grids of runs, their table, plots and gates;
//! - [`report`]: PNG maps and charts, tables, terminal summaries;
//! - [`options`]: the run options and their defaults, shared by the CLI and sweep files.

pub mod allocator;
pub mod headless;
pub mod inspect;
pub mod options;
pub mod pipeline;
pub mod progress;
pub mod report;
pub mod sweep;

/// An empty scratch folder for a unit test, unique to the test process.
#[cfg(test)]
pub(crate) fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ufo-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}
