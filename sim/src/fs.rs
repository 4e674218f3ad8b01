//! Files written whole or not at all: into a temporary file in the same folder, then renamed
//! into place, so that a crash or an error never leaves a half-written file under the real name.

use std::io;
use std::path::{Path, PathBuf};

/// The temporary name `path` is written under: the same folder (so the rename is atomic) and
/// `.tmp` appended to the file name.
pub fn temporary_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Runs `write` on the temporary path, then renames it to `path`; on error the temporary file
/// is removed and `path` is left as it was.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> io::Result<()>) -> io::Result<()> {
    let tmp = temporary_path(path);
    let result = write(&tmp).and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |tmp| std::fs::write(tmp, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_neither_file_nor_temporary() {
        let dir = std::env::temp_dir().join(format!("sim-fs-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("test folder");
        let path = dir.join("a.json");
        write_atomic(&path, b"one").expect("write");
        assert_eq!(std::fs::read(&path).expect("read"), b"one");
        let err = write_atomic_with(&path, |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(io::Error::other("failed half way"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&path).expect("read"), b"one", "the old file stays");
        assert!(!temporary_path(&path).exists(), "no temporary file left");
        assert_eq!(
            temporary_path(&path).file_name().and_then(|n| n.to_str()),
            Some("a.json.tmp")
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
