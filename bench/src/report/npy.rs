//! NumPy's `.npy` files (format version 1.0, NEP 1), for arrays that Python tools read with
//! `numpy.load`. Written by hand: the format is a 10-byte preamble and a Python-literal header
//! padded to 64 bytes, and the crates that write it bring ndarray along.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

/// One field of a record array: its name, NumPy type string (`<f4`, `|u1`, `<u4`) and bytes.
#[derive(Clone, Copy, Debug)]
pub struct Field {
    pub name: &'static str,
    pub dtype: &'static str,
    pub size: usize,
}

/// The header of an array of `shape`, element type `descr` (a Python literal: `'<f4'` or a
/// list of fields).
fn header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut dict = format!("{{'descr': {descr}, 'fortran_order': False, 'shape': {shape}, }}");
    // Magic (6) + version (2) + length (2) + dict + newline, padded to a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// A C-ordered `f32` array of `shape` (its product must be `data.len()`).
pub fn f32_array(shape: &[usize], data: &[f32]) -> Vec<u8> {
    debug_assert_eq!(shape.iter().product::<usize>(), data.len());
    let mut out = header("'<f4'", shape);
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// A one-dimensional record array: `rows` records of the packed little-endian `fields`, each
/// record's bytes from `record(i, &mut buffer)`.
pub fn record_array(fields: &[Field], rows: usize, mut record: impl FnMut(usize, &mut Vec<u8>)) -> Vec<u8> {
    let descr: Vec<String> = fields
        .iter()
        .map(|f| format!("('{}', '{}')", f.name, f.dtype))
        .collect();
    let mut out = header(&format!("[{}]", descr.join(", ")), &[rows]);
    let size: usize = fields.iter().map(|f| f.size).sum();
    out.reserve(rows * size);
    for i in 0..rows {
        let before = out.len();
        record(i, &mut out);
        debug_assert_eq!(out.len() - before, size, "record {i} has the fields' size");
    }
    out
}

/// Writes bytes to `path` atomically.
pub fn save(path: &Path, bytes: &[u8]) -> Result<()> {
    sim::fs::write_atomic_with(path, |tmp| {
        let mut f = std::fs::File::create(tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })
    .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_padded_and_data_follows() {
        let bytes = f32_array(&[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
        let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + len) % 64, 0);
        let dict = std::str::from_utf8(&bytes[10..10 + len]).expect("ascii");
        assert!(dict.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
        assert!(dict.ends_with('\n'));
        assert_eq!(bytes.len(), 10 + len + 24);
        assert_eq!(&bytes[10 + len..10 + len + 4], &1.0f32.to_le_bytes());
        let rec = record_array(
            &[
                Field {
                    name: "a",
                    dtype: "<f4",
                    size: 4,
                },
                Field {
                    name: "b",
                    dtype: "|u1",
                    size: 1,
                },
            ],
            1,
            |_, out| {
                out.extend_from_slice(&2.5f32.to_le_bytes());
                out.push(9);
            },
        );
        let len = u16::from_le_bytes([rec[8], rec[9]]) as usize;
        let dict = std::str::from_utf8(&rec[10..10 + len]).expect("ascii");
        assert!(dict.contains("'descr': [('a', '<f4'), ('b', '|u1')]") && dict.contains("'shape': (1,)"));
        assert_eq!(rec.len(), 10 + len + 5);
    }
}
