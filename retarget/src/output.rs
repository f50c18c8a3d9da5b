//! Writing results: takes in any output format, and the rules that keep inputs and earlier
//! results safe ([`check_output_is_new`], [`check_output_is_not_an_input`], [`StagedFolder`]).

use crate::error::{fail, ResultExt};
use crate::{Error, Result, RigSpec};
use blendshape::{Animation, Rig};
use std::path::PathBuf;

/// The name a take read from `path` goes by in the files it is written into (a GLB's animation
/// name): the file's name without its extension, `take` when there is none.
pub fn take_name_of(path: &std::path::Path) -> String {
    path.file_stem().map_or_else(|| "take".to_string(), |s| s.to_string_lossy().into_owned())
}

/// Writes a take on `target` to `out`: Live Link CSV or JSON by extension, or a `.glb` with the
/// take as a morph-weight animation named `take_name` — added to a copy of the target's own glTF
/// (everything else in it kept; an animation of that name replaced; a `.gltf` made a
/// self-contained GLB) when the target is one (a
/// `.vrm` too: a take on a VRM avatar's expressions drives its morph targets through their binds,
/// and `--out take.vrm` writes the avatar with it), else the target rig written whole; or, for
/// a VRM target, a `.vrma` VRM Animation of its expression weights.
///
/// `nodes` (a profile's `[nodes]`) names the GLB's nodes that the take's head and eye angles
/// turn; they need a `.glb` target (a rig written whole has no such nodes).
pub fn write_take(
    take: &Animation,
    take_name: &str,
    target: &RigSpec,
    rig: &Rig,
    nodes: &blendshape::RotationNodes,
    out: &std::path::Path,
) -> Result<()> {
    check_take_output(out, target, rig)?;
    let extension = out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let glb = matches!(extension.as_deref(), Some("glb" | "vrm"));
    if extension.as_deref() == Some("vrma") {
        blendshape::gltf::write_vrma(take, out)?;
        return Ok(());
    }
    match target.path() {
        Some(original) if glb && crate::rigs::is_gltf_path(original) => {
            blendshape::gltf::add_animation_to_glb(original, None, take, take_name, nodes, out)?
        }
        _ if glb && !nodes.named().is_empty() => {
            fail!(Settings, "the profile's [nodes] name nodes of a .glb target; {} is not one", rig.name())
        }
        _ if glb => blendshape::gltf::write_glb(rig, Some(take), out)?,
        _ => take.write(out)?,
    }
    Ok(())
}

/// Errors unless [`write_take`] can write a take on `target` (loaded as `rig`) to `out`: a
/// `.csv`, `.json`, `.glb` or `.vrm` / `.vrma` (these two for a VRM avatar only). Commands check
/// it before their work, so a long run (a live stream) is not lost to its output's format.
pub fn check_take_output(out: &std::path::Path, target: &RigSpec, rig: &Rig) -> Result<()> {
    let extension = out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let is_vrm = || -> Result<bool> {
        Ok(match target.path() {
            Some(original) if crate::rigs::is_gltf_path(original) => {
                blendshape::gltf::read_vrm_expressions(original)?.is_some()
            }
            _ => false,
        })
    };
    match extension.as_deref() {
        Some("csv" | "json" | "glb") => Ok(()),
        Some("vrm" | "vrma") if is_vrm()? => Ok(()),
        Some("vrm") => fail!(
            Settings,
            "{}: a .vrm output is the target avatar with the take; {} is not a VRM avatar",
            out.display(),
            rig.name()
        ),
        Some("vrma") => fail!(
            Settings,
            "{}: a .vrma carries a VRM avatar's expression weights; {} is not a VRM avatar",
            out.display(),
            rig.name()
        ),
        _ => fail!(
            Settings,
            "{}: a take is written as .csv (Live Link), .json, .glb, or for a VRM avatar .vrm / .vrma",
            out.display()
        ),
    }
}

/// Errors when `out` is one of `inputs` (the same file, by canonical path): a command must never
/// replace what it reads.
pub fn check_output_is_not_an_input(out: &std::path::Path, inputs: &[&std::path::Path]) -> Result<()> {
    let canonical = |p: &std::path::Path| -> Option<PathBuf> {
        if let Ok(c) = p.canonicalize() {
            return Some(c);
        }
        let parent = match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok()?,
            _ => std::env::current_dir().ok()?,
        };
        Some(parent.join(p.file_name()?))
    };
    let Some(target) = canonical(out) else { return Ok(()) };
    for input in inputs {
        let Some(input_path) = canonical(input) else { continue };
        if input_path == target || same_file(out, input) {
            fail!(
                Output,
                "the output {} is an input of this command: write the result elsewhere",
                out.display()
            );
        }
        // An input folder (a fitted bundle) is read whole: nothing is written inside it.
        if input_path.is_dir() && target.starts_with(&input_path) {
            fail!(
                Output,
                "the output {} is inside {}, an input of this command: write the result elsewhere",
                out.display(),
                input.display()
            );
        }
    }
    Ok(())
}

/// Whether `a` and `b` are one file by two names (a hard link): the same device and inode.
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (std::fs::metadata(a), std::fs::metadata(b)) {
            (Ok(a), Ok(b)) => a.is_file() && a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (a, b);
        false
    }
}

/// Errors unless a file can be written at `out` (its folder exists and takes a new file),
/// checked by creating and removing the temporary file a write would use: a command finds out
/// before its work, not after it.
pub fn check_output_is_writable(out: &std::path::Path) -> Result<()> {
    match atomicfile::AtomicFile::create(out) {
        // Dropped uncommitted: the temporary file is removed.
        Ok(probe) => {
            drop(probe);
            Ok(())
        }
        Err(e) => fail!(Output, "cannot write {}: {e}", out.display()),
    }
}

/// Errors when the output file `out` exists and `force` is not given: an existing result is
/// replaced only when asked (and then atomically, as every writer here writes).
pub fn check_output_is_new(out: &std::path::Path, force: bool) -> Result<()> {
    if !force && std::fs::symlink_metadata(out).is_ok() {
        fail!(Exists, "{} exists", out.display());
    }
    Ok(())
}

/// A folder of results written whole: the command writes into [`StagedFolder::path`], a fresh
/// folder beside the destination, and [`StagedFolder::commit`] puts it in the destination's
/// place, so a failed or interrupted run leaves the old results as they were and a new one never
/// mixes its files with an earlier run's. A destination that exists and is not empty is
/// replaced only with `force`.
#[derive(Debug)]
pub struct StagedFolder {
    destination: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl StagedFolder {
    /// Prepares to write `destination`; errors if one of the command's `inputs` lies inside it
    /// (replacing the folder would delete what the command reads).
    pub fn begin(destination: &std::path::Path, force: bool, inputs: &[&std::path::Path]) -> Result<Self> {
        // A folder inside an input folder (a bundle) would be written into what is read.
        check_output_is_not_an_input(
            destination,
            &inputs.iter().copied().filter(|i| i.is_dir()).collect::<Vec<_>>(),
        )?;
        if let Ok(folder) = destination.canonicalize() {
            if let Some(input) =
                inputs.iter().find(|i| i.canonicalize().is_ok_and(|c| c.starts_with(&folder)))
            {
                fail!(
                    Output,
                    "the output folder {} holds {}, an input of this command: write the results elsewhere",
                    destination.display(),
                    input.display()
                );
            }
        }
        let occupied = match std::fs::read_dir(destination) {
            Ok(mut entries) => entries.next().is_some(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(_) if destination.exists() => {
                fail!(Output, "{} exists and is not a folder", destination.display())
            }
            Err(e) => return Err(e).with_context(|| format!("reading {}", destination.display())),
        };
        if occupied && !force {
            fail!(Exists, "{} exists and holds files", destination.display());
        }
        let name = destination
            .file_name()
            .ok_or_else(|| Error::Settings(format!("{} names no folder", destination.display())))?
            .to_string_lossy()
            .into_owned();
        let parent = match destination.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
        remove_stale_staging(&parent, &name)?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&staging);
        std::fs::create_dir(&staging).with_context(|| format!("creating {}", staging.display()))?;
        Ok(Self { destination: destination.to_path_buf(), staging, committed: false })
    }

    /// Where the command writes.
    pub fn path(&self) -> &std::path::Path {
        &self.staging
    }

    /// Moves the finished folder into place (the old one, if any, is removed after).
    pub fn commit(mut self) -> Result<()> {
        let old = self.staging.with_file_name(format!(
            "{}.old",
            self.staging.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        ));
        let had_old = self.destination.exists();
        if had_old {
            std::fs::rename(&self.destination, &old)
                .with_context(|| format!("moving {} aside", self.destination.display()))?;
        }
        if let Err(e) = std::fs::rename(&self.staging, &self.destination) {
            if had_old {
                let _ = std::fs::rename(&old, &self.destination);
            }
            return Err(e).with_context(|| format!("moving the results into {}", self.destination.display()));
        }
        self.committed = true;
        if had_old {
            std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
        }
        Ok(())
    }
}

/// Removes the staging folders (and folders moved aside) that runs into `parent/name` left when
/// they were killed ([`atomicfile::process_is_gone`]).
fn remove_stale_staging(parent: &std::path::Path, name: &str) -> Result<()> {
    let prefix = format!(".{name}.partial-");
    let entries = std::fs::read_dir(parent).with_context(|| format!("reading {}", parent.display()))?;
    for entry in entries {
        let entry = entry.with_context(|| format!("reading {}", parent.display()))?;
        let file_name = entry.file_name();
        let Some(rest) = file_name.to_str().and_then(|n| n.strip_prefix(&prefix)) else { continue };
        let pid = rest.strip_suffix(".old").unwrap_or(rest);
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        if pid.parse::<u32>().is_ok_and(atomicfile::process_is_gone) && is_dir {
            std::fs::remove_dir_all(entry.path()).with_context(|| {
                format!("removing {}, left by a run that was stopped", entry.path().display())
            })?;
        }
    }
    Ok(())
}

impl Drop for StagedFolder {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_takes_format_is_checked_against_its_target_before_any_work() {
        let ben: RigSpec = "builtin:ben".parse().unwrap();
        let rig = ben.load().unwrap();
        for ok in ["take.csv", "take.JSON", "take.glb"] {
            check_take_output(std::path::Path::new(ok), &ben, &rig).unwrap();
        }
        for (bad, says) in [
            ("take.vrma", "not a VRM avatar"),
            ("take.vrm", "not a VRM avatar"),
            ("take.txt", ".csv (Live Link)"),
        ] {
            let message = check_take_output(std::path::Path::new(bad), &ben, &rig).unwrap_err().to_string();
            assert!(message.contains(says) && message.contains(bad), "{message}");
        }
    }

    #[test]
    fn a_new_run_removes_what_killed_runs_left_and_keeps_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let destination = dir.path().join("report");
        // pid_max is at most 2^22 on Linux: these processes never ran.
        let stale = dir.path().join(".report.partial-4000000000");
        let stale_old = dir.path().join(".report.partial-4000000001.old");
        let running = dir.path().join(format!(".report.partial-{}", std::process::id()));
        let other = dir.path().join(".other.partial-4000000000");
        for d in [&stale, &stale_old, &other] {
            std::fs::create_dir_all(d.join("frames")).unwrap();
            std::fs::write(d.join("frames/0.png"), b"part").unwrap();
        }
        let staged = StagedFolder::begin(&destination, false, &[]).unwrap();
        assert_eq!(staged.path(), running);
        if cfg!(target_os = "linux") {
            assert!(!stale.exists() && !stale_old.exists());
        }
        assert!(other.exists(), "another destination's staging is not this run's to remove");
        std::fs::write(staged.path().join("report.md"), b"# report").unwrap();
        staged.commit().unwrap();
        assert_eq!(std::fs::read(destination.join("report.md")).unwrap(), b"# report");
    }
}
