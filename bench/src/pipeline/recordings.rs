//! Finding recordings on disk: our MCAP files, or RELLIS-3D sequence folders as the dataset is
//! distributed (`sim::record::rellis`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use sim::Frame;

use crate::options::Split;

/// How a recording is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// One `.mcap` file of `ufo-bench simulate`.
    Mcap,
    /// One RELLIS-3D sequence folder.
    Rellis,
}

/// One recorded sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Recording {
    /// The sequence's name: the file stem, or the RELLIS-3D folder name (`00000`).
    pub name: String,
    pub path: PathBuf,
    pub format: Format,
}

impl Recording {
    /// Reads every frame.
    pub fn read(&self) -> Result<Vec<Frame>> {
        Ok(match self.format {
            Format::Mcap => sim::record::mcap::read(&self.path)?,
            Format::Rellis => sim::record::rellis::import_sequence(&self.path)?,
        })
    }

    /// The split the sequence belongs to: `train_*`, `eval_*` and `val_*` by name; RELLIS-3D's numbered
    /// sequences as the paper splits them (sequence 3 for evaluation, 0, 1, 2 and 4 for
    /// training); anything else to neither.
    pub fn split(&self) -> Option<Split> {
        if self.name.starts_with(Split::Train.prefix()) {
            Some(Split::Train)
        } else if self.name.starts_with(Split::Eval.prefix()) {
            Some(Split::Eval)
        } else if self.name.starts_with(Split::Validation.prefix()) {
            Some(Split::Validation)
        } else if self.format == Format::Rellis && self.name.bytes().all(|b| b.is_ascii_digit()) {
            match self.name.parse::<u64>() {
                Ok(3) => Some(Split::Eval),
                Ok(_) => Some(Split::Train),
                Err(_) => None,
            }
        } else {
            None
        }
    }
}

/// The recordings at `path`: one `.mcap` file; a RELLIS-3D sequence folder; a `simulate` output
/// (`sequences/*.mcap`); a folder of `.mcap` files; or a folder of RELLIS-3D sequence folders
/// (the dataset's root, or `simulate --rellis`'s `rellis/`). In name order.
pub fn recordings(path: &Path) -> Result<Vec<Recording>> {
    let name_of = |p: &Path| {
        p.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    if path.is_file() {
        return Ok(vec![Recording {
            name: name_of(path),
            path: path.to_path_buf(),
            format: Format::Mcap,
        }]);
    }
    if sim::record::rellis::is_sequence(path) {
        let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        return Ok(vec![Recording {
            name: abs
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            path: path.to_path_buf(),
            format: Format::Rellis,
        }]);
    }
    let dir = if path.join("sequences").is_dir() {
        path.join("sequences")
    } else {
        path.to_path_buf()
    };
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    let mcap: Vec<Recording> = entries
        .iter()
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "mcap"))
        .map(|p| Recording {
            name: name_of(p),
            path: p.clone(),
            format: Format::Mcap,
        })
        .collect();
    if !mcap.is_empty() {
        return Ok(mcap);
    }
    let rellis: Vec<Recording> = entries
        .iter()
        .filter(|p| sim::record::rellis::is_sequence(p))
        .map(|p| Recording {
            name: p
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            path: p.clone(),
            format: Format::Rellis,
        })
        .collect();
    anyhow::ensure!(
        !rellis.is_empty(),
        "{}: no recordings: neither .mcap files (run `ufo-bench simulate` first) nor RELLIS-3D \
         sequence folders (with os1_cloud_node_kitti_bin/)",
        dir.display()
    );
    Ok(rellis)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(name: &str, format: Format) -> Recording {
        Recording {
            name: name.into(),
            path: PathBuf::from(name),
            format,
        }
    }

    #[test]
    fn splits_follow_the_names_and_the_papers_rellis_split() {
        assert_eq!(rec("train_00", Format::Mcap).split(), Some(Split::Train));
        assert_eq!(rec("val_00", Format::Mcap).split(), Some(Split::Validation));
        assert_eq!(rec("eval_01", Format::Rellis).split(), Some(Split::Eval));
        assert_eq!(rec("00003", Format::Rellis).split(), Some(Split::Eval));
        for train in ["00000", "00001", "00002", "00004"] {
            assert_eq!(rec(train, Format::Rellis).split(), Some(Split::Train), "{train}");
        }
        assert_eq!(
            rec("00003", Format::Mcap).split(),
            None,
            "the RELLIS-3D rule is for its folders"
        );
        assert_eq!(rec("campus", Format::Rellis).split(), None);
    }

    #[test]
    fn folders_of_rellis_sequences_and_of_mcap_files_are_found() {
        let dir = crate::scratch("recordings");
        for seq in ["00001", "00000"] {
            std::fs::create_dir_all(dir.join("rellis").join(seq).join("os1_cloud_node_kitti_bin")).expect("mkdir");
        }
        std::fs::create_dir_all(dir.join("rellis").join("calibration")).expect("mkdir");
        let found = recordings(&dir.join("rellis")).expect("dataset root");
        let names: Vec<&str> = found.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["00000", "00001"]);
        assert!(found.iter().all(|r| r.format == Format::Rellis));
        let one = recordings(&dir.join("rellis").join("00001")).expect("one sequence");
        assert_eq!((one.len(), one[0].name.as_str()), (1, "00001"));
        std::fs::create_dir_all(dir.join("sim").join("sequences")).expect("mkdir");
        std::fs::write(dir.join("sim").join("sequences").join("eval_00.mcap"), b"").expect("file");
        let sim = recordings(&dir.join("sim")).expect("simulate output");
        assert_eq!((sim[0].name.as_str(), sim[0].format), ("eval_00", Format::Mcap));
        let err = recordings(&dir.join("rellis").join("calibration")).expect_err("nothing there");
        assert!(err.to_string().contains("no recordings"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
