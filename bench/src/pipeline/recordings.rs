//! Finding recordings on disk.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// The recordings under a folder (`sequences/*.mcap` of `simulate`) or one file.
pub fn recordings(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let dir = if path.join("sequences").is_dir() {
        path.join("sequences")
    } else {
        path.to_path_buf()
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    anyhow::ensure!(
        !files.is_empty(),
        "{}: no .mcap recordings (run `ufo-bench simulate` first)",
        dir.display()
    );
    Ok(files)
}
