//! Where rigs come from ([`RigSpec`]), and describing them.

use crate::error::{fail, ResultExt};
use crate::{Error, Result};
use blendshape::procedural::{self, BuiltinRig};
use blendshape::{Manifest, Rig, WeightPolicy};
use std::path::PathBuf;

/// Where a rig comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum RigSpec {
    /// One of [`procedural::BUILTIN_NAMES`].
    Builtin(String),
    /// A rig manifest (TOML).
    Manifest(PathBuf),
}

impl std::str::FromStr for RigSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.strip_prefix("builtin:") {
            Some(name) if procedural::BUILTIN_NAMES.contains(&name) => Ok(RigSpec::Builtin(name.into())),
            Some(name) => {
                Err(format!("no built-in rig `{name}` (there are: {})", procedural::BUILTIN_NAMES.join(", ")))
            }
            None => Ok(RigSpec::Manifest(PathBuf::from(s))),
        }
    }
}

impl RigSpec {
    /// The manifest's path, for a rig read from a file.
    pub fn path(&self) -> Option<&std::path::Path> {
        match self {
            RigSpec::Builtin(_) => None,
            RigSpec::Manifest(path) => Some(path),
        }
    }

    /// Loads the rig.
    pub fn load(&self) -> Result<Rig> {
        match self {
            RigSpec::Builtin(name) => Ok(builtin(name)?.rig),
            RigSpec::Manifest(path) if self.is_gltf() => blendshape::gltf::load_gltf(path, None)
                .with_context(|| format!("loading rig {}", path.display())),
            RigSpec::Manifest(path) => {
                Manifest::load(path).with_context(|| format!("loading rig {}", path.display()))
            }
        }
    }

    /// Every file loading the rig reads (none for a built-in one): a manifest and what it
    /// names, or a glTF file and its buffers and images.
    pub fn input_files(&self) -> Result<Vec<std::path::PathBuf>> {
        match self {
            RigSpec::Builtin(_) => Ok(Vec::new()),
            RigSpec::Manifest(path) if self.is_gltf() => {
                blendshape::gltf::input_files(path).with_context(|| format!("reading rig {}", path.display()))
            }
            RigSpec::Manifest(path) => {
                Manifest::input_files(path).with_context(|| format!("reading rig {}", path.display()))
            }
        }
    }

    /// Whether the rig is a glTF file itself rather than a manifest ([`is_gltf_path`]).
    pub fn is_gltf(&self) -> bool {
        self.path().is_some_and(is_gltf_path)
    }
}

/// Whether `path` is a glTF file: named `.gltf`, `.glb` or `.vrm` (a VRM avatar is a GLB), or
/// whatever its name, a file that opens with the GLB magic `glTF` — the content decides, not
/// only the extension.
pub fn is_gltf_path(path: &std::path::Path) -> bool {
    let named = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| ["glb", "gltf", "vrm"].iter().any(|g| e.eq_ignore_ascii_case(g)));
    named || starts_with_glb_magic(path)
}

fn starts_with_glb_magic(path: &std::path::Path) -> bool {
    use std::io::Read;
    // Only a regular file is opened: a FIFO would block the read.
    if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
        return false;
    }
    let mut magic = [0u8; 4];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut magic)).is_ok() && &magic == b"glTF"
}

/// `inspect` on a glTF file: its meshes with their vertex and morph target counts.
pub fn describe_gltf(path: &std::path::Path) -> Result<String> {
    let meshes =
        blendshape::gltf::list_meshes(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = format!("{}: {} meshes\n", path.display(), meshes.len());
    for m in meshes {
        let shown: Vec<&str> = m.targets.iter().take(12).map(String::as_str).collect();
        out.push_str(&format!(
            "  mesh `{}`{}: {} vertices, {} morph targets{}{}\n",
            m.name,
            if m.in_rig { " (the rig)" } else { "" },
            m.vertices,
            m.targets.len(),
            if shown.is_empty() { String::new() } else { format!(": {}", shown.join(", ")) },
            if m.targets.len() > shown.len() { ", …" } else { "" }
        ));
    }
    Ok(out)
}

impl RigSpec {
    /// The rig's expression space: a built-in rig's carries the constraints its meanings imply;
    /// a manifest rig's those its names show.
    pub fn expression_space(&self, rig: &Rig) -> Result<blendshape::ExpressionSpace> {
        Ok(match self {
            RigSpec::Builtin(name) => builtin(name)?.expression_space(),
            RigSpec::Manifest(_) => {
                let names: Vec<&str> = rig.shape_names().collect();
                blendshape::ExpressionSpace::for_names(&names).with_face_regions(rig)
            }
        })
    }
}

pub(crate) fn builtin(name: &str) -> Result<BuiltinRig> {
    match procedural::builtin(name) {
        Some(rig) => Ok(rig),
        None => fail!(Settings, "no built-in rig `{name}`"),
    }
}

/// Parses `name=value,name=value` into a weight vector for `rig` (unnamed shapes are 0).
pub fn parse_weights(rig: &Rig, text: &str) -> Result<Vec<f32>> {
    let mut w = vec![0.0; rig.shape_count()];
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (name, value) =
            part.split_once('=').ok_or_else(|| Error::Settings(format!("`{part}` is not `name=value`")))?;
        let k = rig.shape_index(name.trim()).ok_or_else(|| {
            Error::Settings(format!(
                "rig {} has no shape `{}` (see `faceretarget inspect`)",
                rig.name(),
                name.trim()
            ))
        })?;
        w[k] = value
            .trim()
            .parse()
            .map_err(|_| Error::Settings(format!("`{value}` is not a number (shape `{name}`)")))?;
    }
    Ok(rig.check_weights(&w, (0.0, 1.0), WeightPolicy::Reject)?)
}

/// A one-paragraph description of a rig.
pub fn describe(rig: &Rig) -> String {
    let (lo, hi) = rig.bounds();
    let units = match rig.units() {
        blendshape::Units::Unknown => "units".to_string(),
        u => format!("{u:?}").to_lowercase(),
    };
    let names: Vec<&str> = rig.shape_names().collect();
    format!(
        "{}: {} vertices, {} triangles, {} shapes ({} stored dense), uvs: {}\n  size {:.2} × {:.2} × {:.2} {}\n  shapes: {}",
        rig.name(),
        rig.vertex_count(),
        rig.triangles().len(),
        rig.shape_count(),
        rig.dense_shape_count(),
        if rig.uvs().is_some() { "yes" } else { "no" },
        hi[0] - lo[0],
        hi[1] - lo[1],
        hi[2] - lo[2],
        units,
        names.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_glb_is_read_as_one_whatever_its_name() {
        let dir = tempfile::tempdir().unwrap();
        let ben = procedural::builtin("ben").unwrap().rig;
        let glb = dir.path().join("ben.glb");
        blendshape::gltf::write_glb(&ben, None, &glb).unwrap();
        for name in ["avatar.vrm", "avatar.VRM", "head.bin", "head"] {
            let renamed = dir.path().join(name);
            std::fs::copy(&glb, &renamed).unwrap();
            let spec = RigSpec::Manifest(renamed);
            assert!(spec.is_gltf(), "{name}");
            let rig = spec.load().unwrap();
            assert_eq!(
                (rig.vertex_count(), rig.shape_count()),
                (ben.vertex_count(), ben.shape_count()),
                "{name}"
            );
        }
        // A manifest stays a manifest.
        let toml = dir.path().join("rig.toml");
        std::fs::write(&toml, "name = \"x\"\n").unwrap();
        assert!(!RigSpec::Manifest(toml).is_gltf());
    }
}
