//! Files that appear whole or not at all.
//!
//! Every file the toolkit writes — animations, meshes, checkpoints, images, reports, videos —
//! goes through this crate, so a crash, an error or Ctrl-C leaves at its path either the file
//! that was there before or the whole new one, never a part of it.
//!
//! - [`write`] puts a byte buffer at a path.
//! - [`AtomicFile`] is for output that streams: it is a [`Write`](std::io::Write) for encoders,
//!   and [`AtomicFile::temporary`] is a path for writers that open files themselves (an image
//!   library, an external program such as `ffmpeg`). [`AtomicFile::commit`] publishes it;
//!   dropping it uncommitted removes the temporary file.
//!
//! [`remove_stale`] removes what a killed writer left beside a destination (a kill between
//! creating the temporary file and publishing it leaves the temporary file, never a part at the
//! destination); [`process_is_gone`] is the test it uses.
//!
//! Both write a hidden temporary file beside the destination (same folder, so the rename never
//! crosses file systems; its name keeps the destination's extension last, for writers that pick
//! a format by extension), flush it to disk, rename it over the destination and flush the
//! folder, so the rename itself survives a power cut.
//!
//! ```
//! let dir = std::env::temp_dir().join(format!("atomicfile-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//! let path = dir.join("take.csv");
//! atomicfile::write(&path, b"jawOpen\n0.5\n")?;
//!
//! let mut file = atomicfile::AtomicFile::create(&path)?;
//! std::io::Write::write_all(&mut file, b"jawOpen\n0.7\n")?;
//! assert_eq!(std::fs::read(&path)?, b"jawOpen\n0.5\n"); // not yet published
//! file.commit()?;
//! assert_eq!(std::fs::read(&path)?, b"jawOpen\n0.7\n");
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok::<(), std::io::Error>(())
//! ```

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Writes `bytes` to `path` atomically: the old file or the whole new one, never a part.
pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut file = AtomicFile::create(path)?;
    file.write_all(bytes)?;
    file.commit()
}

/// Whether process `pid` is known to have ended: on Linux, no `/proc/PID` (the process
/// table, which every process can read); elsewhere never known, so nothing is taken for stale.
pub fn process_is_gone(pid: u32) -> bool {
    if pid == std::process::id() {
        return false;
    }
    cfg!(target_os = "linux")
        && Path::new("/proc/self").exists()
        && !Path::new("/proc").join(pid.to_string()).exists()
}

/// Removes the temporary files that writers of `destination` left behind when their process was
/// killed before publishing ([`process_is_gone`]); returns how many it removed. Temporary files of
/// running processes (this one included) are left alone.
pub fn remove_stale(destination: &Path) -> std::io::Result<usize> {
    let Some(name) = destination.file_name() else { return Ok(0) };
    let prefix = format!(".{}.", name.to_string_lossy());
    let entries = match std::fs::read_dir(folder_of(destination)) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e),
    };
    let mut removed = 0;
    for entry in entries {
        let entry = entry?;
        let file_name = entry.file_name();
        let Some(rest) = file_name.to_str().and_then(|n| n.strip_prefix(&prefix)) else { continue };
        // `{pid}-{n}.tmp[.ext]`, as `AtomicFile::create` names them.
        let Some((pid, tail)) = rest.split_once('-') else { continue };
        let Some((count, suffix)) = tail.split_once(".tmp") else { continue };
        let ours = suffix.is_empty() || suffix.starts_with('.');
        let (Ok(pid), true, true) = (pid.parse::<u32>(), count.parse::<u64>().is_ok(), ours) else {
            continue;
        };
        if process_is_gone(pid) && entry.file_type()?.is_file() {
            std::fs::remove_file(entry.path())?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// A file being written beside its destination, published by [`AtomicFile::commit`].
#[derive(Debug)]
pub struct AtomicFile {
    destination: PathBuf,
    temporary: PathBuf,
    /// Open for [`Write`]; `None` after commit.
    file: Option<File>,
}

/// Distinguishes temporary files of one process writing the same destination from two threads.
static NEXT: AtomicU64 = AtomicU64::new(0);

impl AtomicFile {
    /// Creates the temporary file for `destination` (its folder must exist). Nothing appears at
    /// `destination` until [`commit`](Self::commit).
    pub fn create(destination: &Path) -> std::io::Result<Self> {
        let name = destination.file_name().ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("{} names no file", destination.display()),
            )
        })?;
        let dir = folder_of(destination);
        let extension = destination.extension().map(|e| e.to_string_lossy().into_owned());
        let temporary = dir.join(format!(
            ".{}.{}-{}.tmp{}",
            name.to_string_lossy(),
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed),
            extension.map(|e| format!(".{e}")).unwrap_or_default()
        ));
        let file = File::create(&temporary)?;
        Ok(Self { destination: destination.to_path_buf(), temporary, file: Some(file) })
    }

    /// Where the file will appear.
    pub fn destination(&self) -> &Path {
        &self.destination
    }

    /// The temporary file's path, for writers that open a path themselves (they may replace
    /// its contents; [`commit`](Self::commit) publishes whatever is there then).
    pub fn temporary(&self) -> &Path {
        &self.temporary
    }

    /// Flushes the file to disk, renames it over the destination and flushes the folder.
    pub fn commit(mut self) -> std::io::Result<()> {
        let result = self.publish();
        if result.is_err() {
            let _ = std::fs::remove_file(&self.temporary);
        }
        result
    }

    fn publish(&mut self) -> std::io::Result<()> {
        // Our handle may not be the file's last writer (see `temporary`): sync what is at the path.
        drop(self.file.take());
        File::open(&self.temporary)?.sync_all()?;
        std::fs::rename(&self.temporary, &self.destination)?;
        // The rename is durable once the folder's entry is; folders cannot be opened for this
        // on every platform, and the file is already whole at its path, so this is best effort.
        if let Ok(dir) = File::open(folder_of(&self.destination)) {
            let _ = dir.sync_all();
        }
        Ok(())
    }

    fn open_file(&mut self) -> std::io::Result<&mut File> {
        self.file.as_mut().ok_or_else(|| std::io::Error::other("the file was already committed"))
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.open_file()?.write(buf)
    }
    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.open_file()?.write_all(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.open_file()?.flush()
    }
}

impl Drop for AtomicFile {
    /// An uncommitted file is abandoned: its temporary file is removed, the destination kept.
    fn drop(&mut self) {
        if self.file.is_some() {
            drop(self.file.take());
            let _ = std::fs::remove_file(&self.temporary);
        }
    }
}

fn folder_of(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stale_temporaries_of_ended_processes_are_removed_and_others_kept() {
        let dir = scratch("stale");
        let path = dir.join("checkpoint.ckpt");
        write(&path, b"whole").unwrap();
        // pid_max is at most 2^22 on Linux: this process never ran.
        let gone = 4_000_000_000u32;
        let stale = dir.join(format!(".checkpoint.ckpt.{gone}-0.tmp.ckpt"));
        let running = dir.join(format!(".checkpoint.ckpt.{}-7.tmp.ckpt", std::process::id()));
        let other = dir.join(format!(".other.ckpt.{gone}-0.tmp.ckpt"));
        let unrelated = dir.join(format!(".checkpoint.ckpt.{gone}-x.tmp"));
        for p in [&stale, &running, &other, &unrelated] {
            std::fs::write(p, b"part").unwrap();
        }
        let removed = remove_stale(&path).unwrap();
        if cfg!(target_os = "linux") {
            assert_eq!(removed, 1);
            assert!(!stale.exists());
        }
        assert!(running.exists() && other.exists() && unrelated.exists());
        assert_eq!(std::fs::read(&path).unwrap(), b"whole");
        assert!(!process_is_gone(std::process::id()));
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("atomicfile-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn replaces_only_on_commit_and_leaves_nothing_behind() {
        let dir = scratch("commit");
        let path = dir.join("a.bin");
        write(&path, b"old").unwrap();
        let mut file = AtomicFile::create(&path).unwrap();
        file.write_all(b"new, longer").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(&dir).len(), 2, "the temporary file sits beside the destination");
        file.commit().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new, longer");
        assert_eq!(entries(&dir), ["a.bin"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_abandoned_file_keeps_the_old_one() {
        let dir = scratch("drop");
        let path = dir.join("a.bin");
        write(&path, b"old").unwrap();
        {
            let mut file = AtomicFile::create(&path).unwrap();
            file.write_all(b"half").unwrap();
        }
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(&dir), ["a.bin"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn writers_that_open_the_path_themselves_are_published() {
        let dir = scratch("path");
        let path = dir.join("frame.exr");
        let file = AtomicFile::create(&path).unwrap();
        assert_eq!(file.temporary().extension().unwrap(), "exr", "the extension stays last");
        std::fs::write(file.temporary(), b"written by someone else").unwrap();
        file.commit().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"written by someone else");
        assert_eq!(entries(&dir), ["frame.exr"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn failures_leave_no_temporary_file() {
        let dir = scratch("fail");
        let missing = dir.join("no-such-folder").join("a.bin");
        assert!(write(&missing, b"x").is_err());
        let err = AtomicFile::create(Path::new("/")).unwrap_err();
        assert!(err.to_string().contains("names no file"), "{err}");
        // The destination is a folder: the rename fails and the temporary file goes.
        let folder = dir.join("taken");
        std::fs::create_dir(&folder).unwrap();
        std::fs::write(folder.join("inside"), b"").unwrap();
        assert!(write(&folder, b"x").is_err());
        assert_eq!(entries(&dir), ["taken"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn threads_writing_one_path_each_publish_a_whole_file() {
        let dir = scratch("threads");
        let path = dir.join("a.bin");
        std::thread::scope(|s| {
            for t in 0..8u8 {
                let path = &path;
                s.spawn(move || write(path, &vec![t; 64 << 10]).unwrap());
            }
        });
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), 64 << 10);
        assert!(bytes.iter().all(|&b| b == bytes[0]), "one writer's bytes, whole");
        assert_eq!(entries(&dir), ["a.bin"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
