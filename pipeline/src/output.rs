//! Output that is all there or not there: files and folders are written under a temporary name
//! beside their destination and renamed into place only once complete.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Writes `lines` (each without its newline) to `path` atomically. A path that exists and is
/// not a regular file (`/dev/null`, a named pipe, a terminal) is written to as it is: renaming
/// a file over it would replace the device.
pub fn write_lines_atomic(path: &Path, lines: impl IntoIterator<Item = String>) -> Result<()> {
    if fs::metadata(path).is_ok_and(|m| !m.is_file() && !m.is_dir()) {
        let f = fs::OpenOptions::new()
            .write(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        let mut w = BufWriter::new(f);
        for l in lines {
            w.write_all(l.as_bytes())?;
            w.write_all(b"\n")?;
        }
        return w
            .flush()
            .with_context(|| format!("writing {}", path.display()));
    }
    let dir = parent_of(path);
    fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let tmp = tempfile::NamedTempFile::new_in(&dir)
        .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
    {
        let mut w = BufWriter::new(tmp.as_file());
        for l in lines {
            w.write_all(l.as_bytes())?;
            w.write_all(b"\n")?;
        }
        w.flush()
            .with_context(|| format!("writing {}", path.display()))?;
    }
    tmp.persist(path)
        .with_context(|| format!("moving the finished file to {}", path.display()))?;
    Ok(())
}

/// A folder being filled: a temporary sibling of the destination until [`StagedDir::commit`].
/// Dropped without commit, it is removed and the destination is untouched.
pub struct StagedDir {
    tmp: Option<tempfile::TempDir>,
    dest: PathBuf,
    force: bool,
}

impl StagedDir {
    /// Refuses a destination that exists and is not empty unless `force`.
    pub fn new(dest: &Path, force: bool) -> Result<Self> {
        if dest.exists() {
            let non_empty = fs::read_dir(dest)
                .with_context(|| format!("reading {}", dest.display()))?
                .next()
                .is_some();
            if non_empty && !force {
                bail!(
                    "{} exists and is not empty; choose another --out or pass --force to replace it",
                    dest.display()
                );
            }
        }
        let parent = parent_of(dest);
        fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
        let tmp = tempfile::Builder::new()
            .prefix(".stackpick-partial-")
            .tempdir_in(&parent)
            .with_context(|| format!("creating a temporary folder in {}", parent.display()))?;
        Ok(Self {
            tmp: Some(tmp),
            dest: dest.to_path_buf(),
            force,
        })
    }

    pub fn path(&self) -> &Path {
        self.tmp.as_ref().expect("not committed").path()
    }

    /// Moves the finished folder into place.
    pub fn commit(mut self) -> Result<()> {
        let tmp = self.tmp.take().expect("not committed").keep();
        if self.dest.exists() {
            if !self.force && fs::read_dir(&self.dest)?.next().is_some() {
                bail!("{} appeared while writing", self.dest.display());
            }
            fs::remove_dir_all(&self.dest)
                .with_context(|| format!("removing the old {}", self.dest.display()))?;
        }
        fs::rename(&tmp, &self.dest).with_context(|| {
            format!(
                "moving the finished folder {} to {}",
                tmp.display(),
                self.dest.display()
            )
        })?;
        Ok(())
    }
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(
            "{msg:>10} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta})",
        )
        .expect("valid template"),
    );
    pb.set_message(what.to_owned());
    pb
}

/// A file name made of the safe characters of `id`.
pub fn safe_name(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// FNV-1a of a string: a stable style seed from a scene id.
pub fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Written to a named pipe (as to `/dev/null`), the lines go through it and the pipe stays a
    /// pipe: no file is renamed over it.
    #[cfg(unix)]
    #[test]
    fn a_path_that_is_not_a_file_is_written_to_not_replaced() {
        use std::os::unix::fs::FileTypeExt;
        let tmp = tempfile::tempdir().unwrap();
        let fifo = tmp.path().join("pipe");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .expect("mkfifo runs");
        assert!(made.success());
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || fs::read_to_string(fifo).unwrap())
        };
        write_lines_atomic(&fifo, ["a".to_owned(), "b".to_owned()]).unwrap();
        assert_eq!(reader.join().unwrap(), "a\nb\n");
        assert!(fs::metadata(&fifo).unwrap().file_type().is_fifo());
        // A regular file is still replaced whole.
        let file = tmp.path().join("f.jsonl");
        fs::write(&file, "old\nlonger old\n").unwrap();
        write_lines_atomic(&file, ["new".to_owned()]).unwrap();
        assert_eq!(fs::read_to_string(&file).unwrap(), "new\n");
    }
}
