//! The folders and files a command reads from or writes to, checked before any work starts, so
//! that an odd place gets an error that says what is wrong with it instead of an OS error from
//! deep inside (`File exists` for a run folder that is a file, `Not a directory` for a symlink
//! loop, "no version folder" for a dataset path that does not resolve).
//!
//! Symbolic links are followed: a dataset or output folder reached through a link works. A
//! link loop or a dangling link is named as such. Read-only places, full disks and other
//! failures of the writes themselves are left to the writes (`crate::atomic`), which name the
//! file and the OS's reason.

use std::io::ErrorKind;
use std::path::Path;

use crate::{OccDataError, Result};

/// What stands at `path`, following links: `Ok(None)` when nothing does (and no link points
/// nowhere), `Ok(Some(metadata))` otherwise; a link loop or dangling link is an error.
fn resolve(path: &Path) -> Result<Option<std::fs::Metadata>> {
    match std::fs::metadata(path) {
        Ok(m) => Ok(Some(m)),
        Err(e) => match std::fs::symlink_metadata(path) {
            // a link stands there but does not resolve
            Ok(_) => {
                let reason = match std::fs::read_link(path) {
                    Ok(target) if e.kind() == ErrorKind::NotFound => format!(
                        "a symbolic link to {}, which does not exist",
                        target.display()
                    ),
                    _ if e.raw_os_error() == Some(40) => {
                        "a symbolic link that loops (it leads back to itself)".to_owned()
                    }
                    _ => format!("a symbolic link that does not resolve ({e})"),
                };
                Err(OccDataError::invalid(path, reason))
            }
            // nothing there, or a parent is a file (reported by `parent_ok` for outputs)
            Err(_) if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::NotADirectory) => {
                Ok(None)
            }
            // ELOOP or ENOTDIR on a parent: report the OS's reason
            Err(_) => Err(OccDataError::io(path, e)),
        },
    }
}

/// `path` as a folder to read from (a dataset root, a prediction folder): it must exist and be
/// a folder. `what` names it in the error ("the dataset folder").
///
/// # Errors
/// [`OccDataError::Invalid`] naming `path`: missing, not a folder, or a link that does not
/// resolve; [`OccDataError::Io`] when it cannot be examined.
pub fn input_dir(path: &Path, what: &str) -> Result<()> {
    match resolve(path)? {
        None => Err(OccDataError::invalid(
            path,
            format!("{what} does not exist"),
        )),
        Some(m) if !m.is_dir() => Err(OccDataError::invalid(
            path,
            format!("{what} is a file, not a folder"),
        )),
        Some(_) => Ok(()),
    }
}

/// `path` as a folder to write into (a run folder, a prediction folder, a dataset to write):
/// missing (it will be created, with its parents) or a folder.
///
/// # Errors
/// [`OccDataError::Invalid`] naming `path` when a file or an unresolvable link stands there, or
/// when a parent is a file.
pub fn output_dir(path: &Path, what: &str) -> Result<()> {
    match resolve(path)? {
        Some(m) if !m.is_dir() => Err(OccDataError::invalid(
            path,
            format!("{what} is a file; give a folder (it is created when missing)"),
        )),
        Some(_) => Ok(()),
        None => parent_ok(path),
    }
}

/// `path` as a file to write (a report, a picture): missing or a file, not a folder.
///
/// # Errors
/// [`OccDataError::Invalid`] naming `path` when a folder or an unresolvable link stands there,
/// or when a parent is a file.
pub fn output_file(path: &Path, what: &str) -> Result<()> {
    match resolve(path)? {
        Some(m) if m.is_dir() => Err(OccDataError::invalid(
            path,
            format!("{what} is a folder; give a file name"),
        )),
        Some(_) => Ok(()),
        None => parent_ok(path),
    }
}

/// The nearest existing ancestor of a missing `path` must be a folder.
fn parent_ok(path: &Path) -> Result<()> {
    let mut at = path.parent();
    while let Some(p) = at.filter(|p| !p.as_os_str().is_empty()) {
        if let Some(m) = resolve(p)? {
            return if m.is_dir() {
                Ok(())
            } else {
                Err(OccDataError::invalid(
                    path,
                    format!("cannot be created: {} is a file", p.display()),
                ))
            };
        }
        at = p.parent();
    }
    Ok(())
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::os::unix::fs::symlink;

    #[test]
    fn odd_places_get_errors_that_say_what_is_odd() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::create_dir(d.join("folder")).expect("mkdir");
        std::fs::write(d.join("file"), b"x").expect("file");
        symlink("folder", d.join("link")).expect("link");
        symlink("loop", d.join("loop")).expect("loop");
        symlink("missing", d.join("dangling")).expect("dangling");
        let msg = |r: Result<()>| r.err().map(|e| crate::error_chain(&e)).unwrap_or_default();

        assert!(input_dir(&d.join("folder"), "the dataset folder").is_ok());
        assert!(input_dir(&d.join("link"), "the dataset folder").is_ok());
        let m = msg(input_dir(&d.join("loop"), "the dataset folder"));
        assert!(
            m.contains("a symbolic link that loops") && m.contains("loop"),
            "{m}"
        );
        let m = msg(input_dir(&d.join("dangling"), "the dataset folder"));
        assert!(
            m.contains("a symbolic link to missing, which does not exist"),
            "{m}"
        );
        let m = msg(input_dir(&d.join("nothing"), "the dataset folder"));
        assert!(m.starts_with("the dataset folder does not exist"), "{m}");
        let m = msg(input_dir(&d.join("file"), "the dataset folder"));
        assert!(m.contains("is a file, not a folder"), "{m}");

        assert!(output_dir(&d.join("new/deeper"), "the run folder").is_ok());
        assert!(output_dir(&d.join("link"), "the run folder").is_ok());
        let m = msg(output_dir(&d.join("file"), "the run folder"));
        assert!(m.starts_with("the run folder is a file"), "{m}");
        let m = msg(output_dir(&d.join("file/sub"), "the run folder"));
        assert!(
            m.contains("cannot be created") && m.contains("is a file"),
            "{m}"
        );
        let m = msg(output_dir(&d.join("loop"), "the run folder"));
        assert!(m.contains("loops"), "{m}");

        assert!(output_file(&d.join("file"), "--out").is_ok());
        assert!(output_file(&d.join("new/report.json"), "--out").is_ok());
        let m = msg(output_file(&d.join("folder"), "--out"));
        assert!(m.starts_with("--out is a folder"), "{m}");
        let m = msg(output_file(&d.join("dangling"), "--out"));
        assert!(m.contains("does not exist"), "{m}");
    }
}
