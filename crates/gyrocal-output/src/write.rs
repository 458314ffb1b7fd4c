//! Safe output: every result is written to a temporary file beside its destination and renamed
//! into place, so a reader never sees a half-written file, and an existing file is replaced only
//! when the caller says so.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors writing an output.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The destination exists and overwriting was not allowed.
    #[error("{path} already exists; pass --force to replace it")]
    Exists {
        /// The destination.
        path: PathBuf,
    },
    /// A stop was requested (Ctrl-C) before the file was put in place: nothing was written.
    #[error("interrupted: {path} was not written")]
    Interrupted {
        /// The destination.
        path: PathBuf,
    },
    /// The write failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The destination.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Permissions of the files we write: readable by everyone, writable by the owner, as for any
/// file a tool creates (a temporary file would otherwise keep its private 0600).
pub fn output_permissions() -> Option<std::fs::Permissions> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        Some(std::fs::Permissions::from_mode(0o644))
    }
    #[cfg(not(unix))]
    {
        // Elsewhere a temporary file already has an ordinary file's permissions.
        None
    }
}

/// A temporary-file builder for outputs: hidden name, ordinary permissions.
pub fn output_tempfile_builder<'a>(suffix: &'a str) -> tempfile::Builder<'a, 'a> {
    let mut b = tempfile::Builder::new();
    b.prefix(".gyrocal-").suffix(suffix);
    if let Some(p) = output_permissions() {
        b.permissions(p);
    }
    b
}

/// Writes `bytes` to `path` atomically (temporary file in the same directory, flushed to disk,
/// then renamed). Refuses to replace an existing file unless `force`.
pub fn write_atomic(path: &Path, bytes: &[u8], force: bool) -> Result<(), WriteError> {
    if !force && path.exists() {
        return Err(WriteError::Exists {
            path: path.to_owned(),
        });
    }
    let io = |source| WriteError::Io {
        path: path.to_owned(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
        _ => PathBuf::from("."),
    };
    let mut tmp = output_tempfile_builder(".tmp")
        .tempfile_in(&dir)
        .map_err(io)?;
    tmp.write_all(bytes).map_err(io)?;
    tmp.as_file().sync_all().map_err(io)?;
    persist(tmp.into_temp_path(), path, force)
}

/// Moves a complete temporary output (flushed to disk by the caller) to `path`, replacing an
/// existing file only with `force`; unless a stop was requested, the last moment to abandon
/// the output (the temporary file is then deleted).
pub fn persist(temp: tempfile::TempPath, path: &Path, force: bool) -> Result<(), WriteError> {
    if crate::interrupt::requested() {
        return Err(WriteError::Interrupted {
            path: path.to_owned(),
        });
    }
    let io = |source| WriteError::Io {
        path: path.to_owned(),
        source,
    };
    if force {
        temp.persist(path).map_err(|e| io(e.error))
    } else {
        // persist_noclobber closes the race between an earlier check and the rename.
        temp.persist_noclobber(path).map_err(|e| {
            if e.error.kind() == std::io::ErrorKind::AlreadyExists {
                WriteError::Exists {
                    path: path.to_owned(),
                }
            } else {
                io(e.error)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_and_no_clobber() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.json");
        write_atomic(&p, b"one", false).unwrap();
        let e = write_atomic(&p, b"two", false).unwrap_err();
        assert!(matches!(e, WriteError::Exists { .. }));
        assert!(e.to_string().contains("--force"));
        assert_eq!(std::fs::read(&p).unwrap(), b"one");
        write_atomic(&p, b"three", true).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"three");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(
                std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
                0o644
            );
        }
        // No temporary files are left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        let e = write_atomic(&dir.path().join("missing/dir/x"), b"", false).unwrap_err();
        assert!(e.to_string().contains("missing/dir/x"));
    }
}
