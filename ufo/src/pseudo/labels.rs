//! Pseudo-label files: one safetensors file per sequence with `labels` (u8), `uncertainty`
//! (f32) and `points` (u32), each `[frames, rows, cols]`, and the BEV grid as JSON in the
//! metadata (`grid`). Readable from Python with `safetensors.numpy.load_file`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};
use sim::BevGrid;

use crate::pseudo::aggregate::PseudoLabels;

/// Errors reading a pseudo-label file, naming the file. The I/O error's text is part of the
/// message and not also its `source()`: an error chain printed whole (`{:#}`, as `ufo-bench`
/// does) would say it twice.
#[derive(Debug, thiserror::Error)]
pub enum LabelsError {
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
}

/// Encodes the pseudo-labels of a sequence.
pub fn encode(grid: &BevGrid, frames: &[PseudoLabels]) -> Vec<u8> {
    let shape = vec![frames.len(), grid.rows(), grid.cols()];
    let labels: Vec<u8> = frames.iter().flat_map(|f| f.labels.iter().copied()).collect();
    let unc: Vec<u8> = frames
        .iter()
        .flat_map(|f| f.uncertainty.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    let pts: Vec<u8> = frames
        .iter()
        .flat_map(|f| f.points.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    let views = [
        (
            "labels",
            TensorView::new(Dtype::U8, shape.clone(), &labels).expect("labels view"),
        ),
        (
            "points",
            TensorView::new(Dtype::U32, shape.clone(), &pts).expect("points view"),
        ),
        (
            "uncertainty",
            TensorView::new(Dtype::F32, shape, &unc).expect("uncertainty view"),
        ),
    ];
    let meta = HashMap::from([("grid".to_string(), serde_json::to_string(grid).expect("grid json"))]);
    safetensors::serialize(views, Some(meta)).expect("serialize pseudo-labels")
}

/// Encodes per-frame class maps (predictions): `classes` u8 `[frames, rows, cols]` and
/// `frame` u32 `[frames]` (the frames' indices in their sequence), the grid in the metadata.
pub fn encode_classes(grid: &BevGrid, frames: &[u32], classes: &[Vec<u8>]) -> Vec<u8> {
    assert_eq!(frames.len(), classes.len());
    let data: Vec<u8> = classes.iter().flat_map(|c| c.iter().copied()).collect();
    let index: Vec<u8> = frames.iter().flat_map(|f| f.to_le_bytes()).collect();
    let views = [
        (
            "classes",
            TensorView::new(Dtype::U8, vec![classes.len(), grid.rows(), grid.cols()], &data).expect("classes view"),
        ),
        (
            "frame",
            TensorView::new(Dtype::U32, vec![frames.len()], &index).expect("frame view"),
        ),
    ];
    let meta = HashMap::from([("grid".to_string(), serde_json::to_string(grid).expect("grid json"))]);
    safetensors::serialize(views, Some(meta)).expect("serialize class maps")
}

/// Writes the class maps of [`encode_classes`] atomically.
pub fn save_classes(path: &Path, grid: &BevGrid, frames: &[u32], classes: &[Vec<u8>]) -> Result<(), LabelsError> {
    sim::fs::write_atomic(path, &encode_classes(grid, frames, classes)).map_err(|error| LabelsError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// Writes the file atomically.
pub fn save(path: &Path, grid: &BevGrid, frames: &[PseudoLabels]) -> Result<(), LabelsError> {
    sim::fs::write_atomic(path, &encode(grid, frames)).map_err(|error| LabelsError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// Reads a file written by [`save`].
pub fn load(path: &Path) -> Result<(BevGrid, Vec<PseudoLabels>), LabelsError> {
    let bytes = std::fs::read(path).map_err(|error| LabelsError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    let bad = |message: String| LabelsError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(format!("not a safetensors file: {e}")))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let grid_json = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("grid"))
        .ok_or_else(|| bad("metadata field `grid` missing".into()))?;
    let grid: BevGrid =
        serde_json::from_str(grid_json).map_err(|e| bad(format!("metadata field `grid` = {grid_json}: {e}")))?;
    grid.check().map_err(|e| bad(format!("metadata field `grid`: {e}")))?;
    let get = |name: &str, dtype: Dtype| -> Result<TensorView<'_>, LabelsError> {
        let t = st.tensor(name).map_err(|_| bad(format!("tensor `{name}` missing")))?;
        if t.dtype() != dtype || t.shape().len() != 3 || t.shape()[1] != grid.rows() || t.shape()[2] != grid.cols() {
            return Err(bad(format!(
                "tensor `{name}`: {:?} {:?}, expected {dtype:?} [frames, {}, {}]",
                t.dtype(),
                t.shape(),
                grid.rows(),
                grid.cols()
            )));
        }
        Ok(t)
    };
    let (l, u, p) = (
        get("labels", Dtype::U8)?,
        get("uncertainty", Dtype::F32)?,
        get("points", Dtype::U32)?,
    );
    let frames = l.shape()[0];
    if u.shape()[0] != frames || p.shape()[0] != frames {
        return Err(bad("tensors have different frame counts".into()));
    }
    let cells = grid.len();
    let f32s: Vec<f32> = u
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let u32s: Vec<u32> = p
        .data()
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let out = (0..frames)
        .map(|k| PseudoLabels {
            labels: l.data()[k * cells..(k + 1) * cells].to_vec(),
            uncertainty: f32s[k * cells..(k + 1) * cells].to_vec(),
            points: u32s[k * cells..(k + 1) * cells].to_vec(),
        })
        .collect();
    Ok((grid, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_named_and_its_cause_said_once() {
        let path = std::env::temp_dir().join("ufo-no-such-labels.safetensors");
        let e = load(&path).expect_err("no file");
        // The chain as `{:#}` prints it: each error's message, then its source's.
        let mut chain = e.to_string();
        let mut next = std::error::Error::source(&e);
        while let Some(s) = next {
            chain = format!("{chain}: {s}");
            next = s.source();
        }
        assert!(chain.contains("ufo-no-such-labels.safetensors"), "{chain}");
        assert_eq!(chain.matches("os error").count(), 1, "{chain}");
    }
}
