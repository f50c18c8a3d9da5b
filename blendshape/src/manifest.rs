//! Rig manifests (TOML) and the loaders they drive.
//!
//! ```toml
//! name = "ict-face"
//! root = "../../shared/data/ict-facekit"  # relative to this file; paths below are relative to it
//! units = "cm"
//! scale = 1.0                             # positions are multiplied by this after loading
//! empty_shapes = "drop"                   # "error" (default), "drop" or "keep"
//!
//! [mesh]
//! obj = "FaceXModel/generic_neutral_mesh.obj"
//! # or a glTF character whose mesh carries the shapes as morph targets (no [[shapes]] then;
//! # [region] takes vertices, min and max; units default to glTF's metres):
//! # gltf = "avatar.glb"
//! # mesh = "Head"                         # read alone; default: the face (`gltf::load_gltf`)
//! # [[shapes]]                            # optional: pick and rename its morph targets
//! # format = "gltf"                       # include, exclude, names, rename as below; no dir
//!
//! [region]                                # every key optional; a face is kept when all hold
//! vertices = ["0..=9408"]                 # vertex index ranges of the file
//! groups = ["body"]                       # OBJ groups (`g`/`o`) to keep, `*` globs allowed
//! exclude_groups = ["helper-*", "joint-*"]
//! materials = ["M_Face"]                  # `usemtl` names to keep
//! min = [-100.0, 6.2, -100.0]             # neutral-position bounds, in file units
//! max = [100.0, 100.0, 100.0]
//!
//! [[shapes]]                              # one or more shape sources, loaded in order
//! format = "obj"                          # "obj": full positions; "target": MakeHuman deltas
//! dir = "FaceXModel"
//! include = ["*"]                         # globs on file stems; files are taken sorted
//! exclude = ["identity*", "generic_neutral_mesh"]
//! names = []                              # or an explicit list of stems, in this order
//! rename = { "eyeBlink_L" = "blinkLeft" }
//!
//! [identity]                              # optional: another identity of an ICT-style model
//! dir = "FaceXModel"                      # full-position OBJs of identity basis shapes
//! weights = { identity000 = 2.0, identity003 = -1.5 }
//! ```
//!
//! With `[identity]` the neutral becomes `neutral + Σ α_i (identity_i − neutral)` and every
//! shape keeps its delta (measured against the file's own neutral), as ICT-FaceKit builds a new
//! face: the same expressions on a different head.

use crate::error::{LoadError, Location};
use crate::obj::{self, ObjMesh, NO_UV};
use crate::rig::{Delta, Rig, Shape, Units, Uvs};
use crate::target::read_target;
use rayon::prelude::*;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What to do with a shape that moves no vertex of the kept region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EmptyShapes {
    /// Fail with [`LoadError::EmptyShape`].
    #[default]
    Error,
    /// Leave the shape out of the rig.
    Drop,
    /// Keep it (its weight will have no effect).
    Keep,
}

/// A parsed rig manifest. See the module docs for the format.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Rig name (defaults to the manifest's file stem).
    pub name: Option<String>,
    /// Folder the other paths are relative to, itself relative to the manifest's folder.
    #[serde(default)]
    pub root: Option<PathBuf>,
    /// Unit of the files' positions.
    #[serde(default)]
    pub units: Units,
    /// Factor applied to positions after loading.
    pub scale: Option<f32>,
    /// Policy for shapes that move nothing inside the region.
    #[serde(default)]
    pub empty_shapes: EmptyShapes,
    /// The neutral mesh.
    pub mesh: MeshSpec,
    /// Which part of the mesh to keep.
    #[serde(default)]
    pub region: Region,
    /// Where the shapes come from.
    #[serde(default)]
    pub shapes: Vec<ShapeSource>,
    /// Another identity: identity basis shapes blended into the neutral.
    pub identity: Option<IdentitySpec>,
}

/// `[identity]`: identity basis OBJs (full positions, the neutral's topology) and their weights.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentitySpec {
    /// Folder holding the files.
    pub dir: PathBuf,
    /// File stem → weight α.
    pub weights: BTreeMap<String, f32>,
}

/// `[mesh]`: the neutral mesh file: an OBJ (shapes from `[[shapes]]`), or a glTF 2.0 file whose
/// mesh carries the shapes as morph targets.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSpec {
    /// OBJ file of the neutral.
    pub obj: Option<PathBuf>,
    /// glTF (`.gltf` or `.glb`) file ([`crate::gltf::load_gltf`]).
    pub gltf: Option<PathBuf>,
    /// The glTF mesh to read, alone (default: the one with the most morph targets, with the
    /// meshes that move with it, [`crate::gltf::load_gltf`]).
    pub mesh: Option<String>,
}

/// `[region]`: the faces to keep. Empty means everything.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    /// Vertex index ranges, `"a..b"` (half-open) or `"a..=b"` (inclusive).
    #[serde(default)]
    pub vertices: Vec<String>,
    /// Groups to keep (globs).
    #[serde(default)]
    pub groups: Vec<String>,
    /// Groups to leave out (globs), applied after `groups`.
    #[serde(default)]
    pub exclude_groups: Vec<String>,
    /// Materials to keep (globs).
    #[serde(default)]
    pub materials: Vec<String>,
    /// Lower bound on neutral positions, in file units.
    pub min: Option<[f32; 3]>,
    /// Upper bound on neutral positions, in file units.
    pub max: Option<[f32; 3]>,
}

impl Region {
    /// Which of `positions` (the file's vertices, in order) the vertex ranges and bounds keep.
    fn keep_vertices(&self, positions: &[[f32; 3]], manifest_path: &Path) -> Result<Vec<bool>, LoadError> {
        let mut ranges = Vec::new();
        for text in &self.vertices {
            ranges.push(parse_range(text).ok_or_else(|| LoadError::Manifest {
                at: Location::file(manifest_path),
                message: format!("vertex range `{text}` is not `a..b` or `a..=b`"),
            })?);
        }
        let (lo, hi) = (self.min.unwrap_or([f32::NEG_INFINITY; 3]), self.max.unwrap_or([f32::INFINITY; 3]));
        Ok(positions
            .iter()
            .enumerate()
            .map(|(v, p)| {
                (ranges.is_empty() || ranges.iter().any(|&(a, b)| (a..b).contains(&v)))
                    && (0..3).all(|c| lo[c] <= p[c] && p[c] <= hi[c])
            })
            .collect())
    }
}

/// Format of a shape source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeFormat {
    /// One OBJ per shape with full positions and the neutral's topology (ICT-FaceKit).
    Obj,
    /// MakeHuman `.target` / `.target.gz`: sparse `index dx dy dz`.
    Target,
    /// The morph targets of the `[mesh] gltf` file (no `dir`): the selection keys pick and
    /// rename them.
    Gltf,
}

/// `[[shapes]]`: a folder of shape files.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeSource {
    /// File format.
    pub format: ShapeFormat,
    /// Folder holding the files (not for `gltf`).
    #[serde(default)]
    pub dir: Option<PathBuf>,
    /// Stems to take (globs); default all.
    #[serde(default)]
    pub include: Vec<String>,
    /// Stems to leave out (globs).
    #[serde(default)]
    pub exclude: Vec<String>,
    /// Explicit stems in order; overrides `include`.
    #[serde(default)]
    pub names: Vec<String>,
    /// Stem → shape name.
    #[serde(default)]
    pub rename: BTreeMap<String, String>,
}

/// `*`-only glob match (`helper-*`, `*Left`, `eye*Up*`).
pub fn glob_match(pattern: &str, text: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == text;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !text.starts_with(first) || text.len() < first.len() + last.len() || !text.ends_with(last) {
        return false;
    }
    let mut rest = &text[first.len()..text.len() - last.len()];
    for part in &parts[1..parts.len() - 1] {
        match rest.find(part) {
            Some(i) => rest = &rest[i + part.len()..],
            None => return false,
        }
    }
    true
}

fn parse_range(text: &str) -> Option<(usize, usize)> {
    let (a, b, inclusive) = if let Some((a, b)) = text.split_once("..=") {
        (a, b, true)
    } else {
        let (a, b) = text.split_once("..")?;
        (a, b, false)
    };
    let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
    let end = if inclusive { b.checked_add(1)? } else { b };
    (a <= end).then_some((a, end))
}

impl Manifest {
    /// Parses a manifest file.
    pub fn read(path: &Path) -> Result<Self, LoadError> {
        let text = crate::fsutil::read_text(path)
            .map_err(|source| LoadError::Io { at: Location::file(path), source })?;
        Self::parse(&text, path)
    }

    /// Parses manifest text; `path` is used for messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, LoadError> {
        toml::from_str(text).map_err(|e| LoadError::Manifest {
            at: Location::of_toml_error(path, text, &e),
            message: e.message().to_string(),
        })
    }

    /// Loads the rig the manifest at `path` describes.
    pub fn load(path: &Path) -> Result<Rig, LoadError> {
        let manifest = Self::read(path)?;
        let root = manifest.root_of(path);
        let default_name = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        manifest.load_from(&root, default_name.as_deref().unwrap_or("rig"), path)
    }

    /// The folder this manifest's paths are relative to, when it is read from `path`.
    fn root_of(&self, path: &Path) -> PathBuf {
        let base = path.parent().unwrap_or(Path::new("."));
        match &self.root {
            Some(r) => base.join(r),
            None => base.to_path_buf(),
        }
    }

    /// Every file loading the manifest at `path` reads: itself, the mesh (a glTF's buffers and
    /// images too), the shape files it picks (by the same rules [`Manifest::load`] picks them)
    /// and the identity files — what a command must not write over.
    pub fn input_files(path: &Path) -> Result<Vec<PathBuf>, LoadError> {
        let manifest = Self::read(path)?;
        let root = manifest.root_of(path);
        let mut files = vec![path.to_path_buf()];
        match (&manifest.mesh.obj, &manifest.mesh.gltf) {
            (Some(obj), _) => files.push(root.join(obj)),
            (None, Some(gltf)) => files.extend(crate::gltf::input_files(&root.join(gltf))?),
            (None, None) => {}
        }
        for source in manifest.shapes.iter().filter(|s| s.format != ShapeFormat::Gltf) {
            files.extend(list_shape_files(&root, source, path)?.into_iter().map(|(_, file)| file));
        }
        if let Some(identity) = &manifest.identity {
            files.extend(
                identity.weights.keys().map(|stem| root.join(&identity.dir).join(format!("{stem}.obj"))),
            );
        }
        Ok(files)
    }

    /// Loads the rig with paths resolved against `root`; `manifest_path` names the manifest in
    /// errors about its own content.
    pub fn load_from(&self, root: &Path, default_name: &str, manifest_path: &Path) -> Result<Rig, LoadError> {
        let bad = |message: String| LoadError::Manifest { at: Location::file(manifest_path), message };
        let neutral_path = match (&self.mesh.obj, &self.mesh.gltf) {
            (Some(obj), None) if self.mesh.mesh.is_none() => root.join(obj),
            (None, Some(gltf)) => return self.load_gltf(&root.join(gltf), default_name, manifest_path),
            _ => {
                return Err(bad(
                    "[mesh] takes `obj = FILE`, or `gltf = FILE` with an optional `mesh = NAME`".into()
                ))
            }
        };
        let mut mesh = obj::read_obj(&neutral_path)?;

        let keep_group: Vec<bool> = mesh
            .groups
            .iter()
            .map(|g| {
                (self.region.groups.is_empty() || self.region.groups.iter().any(|p| glob_match(p, g)))
                    && !self.region.exclude_groups.iter().any(|p| glob_match(p, g))
            })
            .collect();
        let keep_material: Vec<bool> = mesh
            .materials
            .iter()
            .map(|m| {
                self.region.materials.is_empty() || self.region.materials.iter().any(|p| glob_match(p, m))
            })
            .collect();
        let keep_vertex = self.region.keep_vertices(&mesh.positions, manifest_path)?;

        let mut shapes = Vec::new();
        let mut shape_files = Vec::new();
        for source in &self.shapes {
            for (stem, file) in list_shape_files(root, source, manifest_path)? {
                let name = source.rename.get(&stem).cloned().unwrap_or(stem);
                if shapes.iter().any(|s: &Shape| s.name == name) {
                    return Err(LoadError::DuplicateShape { at: Location::file(&file), name });
                }
                shapes.push(Shape { name, delta: Delta::Dense(Vec::new()) });
                shape_files.push((source.format, file));
            }
        }
        let deltas: Vec<Delta> = shape_files
            .par_iter()
            .map(|(format, file)| read_shape(*format, file, &mesh, &neutral_path))
            .collect::<Result<_, _>>()?;
        for (shape, delta) in shapes.iter_mut().zip(deltas) {
            shape.delta = delta;
        }
        if let Some(identity) = &self.identity {
            // Deltas above are against the file's neutral; only the neutral moves.
            let mut neutral = mesh.positions.clone();
            for (stem, &alpha) in &identity.weights {
                if !alpha.is_finite() {
                    return Err(bad(format!("identity weight `{stem}` = {alpha} is not a finite number")));
                }
                let file = root.join(&identity.dir).join(format!("{stem}.obj"));
                let positions = obj::read_positions_matching(&file, &mesh, &neutral_path)?;
                for ((n, p), b) in neutral.iter_mut().zip(&positions).zip(&mesh.positions) {
                    for c in 0..3 {
                        n[c] += alpha * (p[c] - b[c]);
                    }
                }
            }
            mesh.positions = neutral;
        }

        let full = rig_from_obj(
            &mesh,
            |f| keep_group[mesh.face_group[f] as usize] && keep_material[mesh.face_material[f] as usize],
            shapes,
            self.name.clone().unwrap_or_else(|| default_name.to_string()),
        )
        .map_err(|e| match e {
            crate::RigError::EmptyRegion => LoadError::EmptyRegion { at: Location::file(manifest_path) },
            e => e.into(),
        })?;
        let rig = full.crop(&keep_vertex).map_err(|e| match e {
            crate::RigError::EmptyRegion => LoadError::EmptyRegion { at: Location::file(manifest_path) },
            e => e.into(),
        })?;

        let region = if rig.vertex_count() < mesh.positions.len() { " inside the region" } else { "" };
        let files: Vec<PathBuf> = shape_files.iter().map(|(_, f)| f.clone()).collect();
        self.finish(rig, region, |k| files[k].clone(), manifest_path, self.units)
    }

    /// A rig from a glTF mesh: its morph targets are the shapes; `[region]`'s vertex ranges and
    /// bounds apply (groups and materials are OBJ notions), `units` defaults to glTF's metres.
    fn load_gltf(&self, file: &Path, default_name: &str, manifest_path: &Path) -> Result<Rig, LoadError> {
        let bad = |message: String| LoadError::Manifest { at: Location::file(manifest_path), message };
        if self.identity.is_some()
            || self.shapes.iter().any(|s| s.format != ShapeFormat::Gltf || s.dir.is_some())
        {
            return Err(bad(
                "a glTF mesh brings its shapes (morph targets): [[shapes]] may only be `format = \"gltf\"` \
                 (include, exclude, names, rename; no dir), and there is no [identity]"
                    .into(),
            ));
        }
        if self.shapes.len() > 1 {
            return Err(bad("one [[shapes]] table selects a glTF mesh's morph targets".into()));
        }
        let r = &self.region;
        if !(r.groups.is_empty() && r.exclude_groups.is_empty() && r.materials.is_empty()) {
            return Err(bad(
                "[region] groups and materials are OBJ notions: use vertices, min and max".into()
            ));
        }
        let full = crate::gltf::load_gltf(file, self.mesh.mesh.as_deref())?;
        let full = match self.shapes.first() {
            Some(selection) => select_morph_targets(full, selection, file, manifest_path)?,
            None => full,
        };
        let keep = r.keep_vertices(full.neutral(), manifest_path)?;
        let mut rig = full.crop(&keep).map_err(|e| match e {
            crate::RigError::EmptyRegion => LoadError::EmptyRegion { at: Location::file(manifest_path) },
            e => e.into(),
        })?;
        rig = rig.with_name(self.name.clone().unwrap_or_else(|| default_name.to_string()));
        let region = if rig.vertex_count() < full.vertex_count() { " inside the region" } else { "" };
        let units = if self.units == Units::Unknown { Units::Meters } else { self.units };
        self.finish(rig, region, |_| file.to_path_buf(), manifest_path, units)
    }

    /// What every manifest does last: the empty-shape policy, the scale, the units.
    fn finish(
        &self,
        mut rig: Rig,
        region: &'static str,
        shape_file: impl Fn(usize) -> PathBuf,
        manifest_path: &Path,
        units: Units,
    ) -> Result<Rig, LoadError> {
        let bad = |message: String| LoadError::Manifest { at: Location::file(manifest_path), message };
        let empties: Vec<usize> =
            (0..rig.shape_count()).filter(|&k| rig.shapes()[k].delta.moved_vertices() == 0).collect();
        match (self.empty_shapes, empties.first()) {
            (EmptyShapes::Error, Some(&k)) => {
                return Err(LoadError::EmptyShape {
                    at: Location::file(shape_file(k)),
                    shape: rig.shapes()[k].name.clone(),
                    region,
                })
            }
            (EmptyShapes::Drop, Some(_)) => rig.retain_shapes(|s| s.delta.moved_vertices() > 0),
            _ => {}
        }
        if let Some(scale) = self.scale {
            if !(scale.is_finite() && scale > 0.0) {
                return Err(bad(format!("scale must be a positive number, got {scale}")));
            }
            rig = rig.scaled(scale);
            let (lo, hi) = rig.bounds();
            if lo.iter().chain(&hi).any(|c| !c.is_finite())
                || rig.shapes().iter().any(|s| !s.delta.max_offset().is_finite())
            {
                return Err(bad(format!("scale {scale} makes the rig's positions overflow to infinity")));
            }
        }
        Ok(rig.with_units(units))
    }
}

/// The morph targets `selection` picks (globs or an explicit ordered list) and renames.
fn select_morph_targets(
    rig: Rig,
    selection: &ShapeSource,
    file: &Path,
    manifest_path: &Path,
) -> Result<Rig, LoadError> {
    let bad = |message: String| LoadError::Manifest { at: Location::file(manifest_path), message };
    let has = |name: &str| rig.shape_index(name).is_some();
    if let Some(unused) = selection.rename.keys().find(|n| !has(n)) {
        return Err(bad(format!("rename key `{unused}` names no morph target of {}", file.display())));
    }
    let chosen: Vec<&Shape> = if selection.names.is_empty() {
        rig.shapes()
            .iter()
            .filter(|s| {
                (selection.include.is_empty() || selection.include.iter().any(|p| glob_match(p, &s.name)))
                    && !selection.exclude.iter().any(|p| glob_match(p, &s.name))
            })
            .collect()
    } else {
        let mut out = Vec::new();
        for name in &selection.names {
            let k = rig
                .shape_index(name)
                .ok_or_else(|| bad(format!("shape `{name}` is no morph target of {}", file.display())))?;
            out.push(&rig.shapes()[k]);
        }
        out
    };
    if chosen.is_empty() {
        return Err(bad(format!("the [[shapes]] selection keeps no morph target of {}", file.display())));
    }
    let shapes: Vec<Shape> = chosen
        .into_iter()
        .map(|s| Shape {
            name: selection.rename.get(&s.name).cloned().unwrap_or_else(|| s.name.clone()),
            delta: s.delta.clone(),
        })
        .collect();
    let selected = Rig::new(rig.name(), rig.neutral().to_vec(), rig.triangles().to_vec(), shapes)?
        .with_units(rig.units());
    Ok(match rig.uvs() {
        Some(uvs) => selected.with_uvs(uvs.clone())?,
        None => selected,
    })
}

fn list_shape_files(
    root: &Path,
    source: &ShapeSource,
    manifest_path: &Path,
) -> Result<Vec<(String, PathBuf)>, LoadError> {
    let bad = |message: String| LoadError::Manifest { at: Location::file(manifest_path), message };
    let dir = match (&source.dir, source.format) {
        (_, ShapeFormat::Gltf) => {
            return Err(bad("`format = \"gltf\"` shapes come with `[mesh] gltf = FILE`".into()))
        }
        (Some(dir), _) => root.join(dir),
        (None, _) => return Err(bad("[[shapes]] of OBJ or .target files needs `dir`".into())),
    };
    let stem_of = |file_name: &str| -> Option<String> {
        let stem = match source.format {
            ShapeFormat::Obj => file_name.strip_suffix(".obj"),
            ShapeFormat::Target => {
                file_name.strip_suffix(".target.gz").or_else(|| file_name.strip_suffix(".target"))
            }
            ShapeFormat::Gltf => None,
        };
        stem.map(str::to_string)
    };
    let entries =
        std::fs::read_dir(&dir).map_err(|source| LoadError::Io { at: Location::file(&dir), source })?;
    let mut files: BTreeMap<String, PathBuf> = BTreeMap::new();
    for entry in entries {
        let entry = entry.map_err(|source| LoadError::Io { at: Location::file(&dir), source })?;
        let file_name = entry.file_name().to_string_lossy().into_owned();
        if let Some(stem) = stem_of(&file_name) {
            if let Some(other) = files.insert(stem.clone(), entry.path()) {
                // `a.target` beside `a.target.gz`: which one is meant cannot be guessed.
                let (first, second) =
                    if other < entry.path() { (other, entry.path()) } else { (entry.path(), other) };
                return Err(LoadError::Manifest {
                    at: Location::file(manifest_path),
                    message: format!(
                        "shape `{stem}` has two files, {} and {}: keep one",
                        first.display(),
                        second.display()
                    ),
                });
            }
        }
    }
    if let Some(unused) = source.rename.keys().find(|stem| !files.contains_key(*stem)) {
        return Err(LoadError::Manifest {
            at: Location::file(manifest_path),
            message: format!("rename key `{unused}` names no shape file in {}", dir.display()),
        });
    }
    let chosen: Vec<(String, PathBuf)> = if source.names.is_empty() {
        files
            .into_iter()
            .filter(|(stem, _)| {
                (source.include.is_empty() || source.include.iter().any(|p| glob_match(p, stem)))
                    && !source.exclude.iter().any(|p| glob_match(p, stem))
            })
            .collect()
    } else {
        let mut out = Vec::new();
        for name in &source.names {
            let file = files.get(name).ok_or_else(|| LoadError::Manifest {
                at: Location::file(manifest_path),
                message: format!("shape `{name}` has no file in {}", dir.display()),
            })?;
            out.push((name.clone(), file.clone()));
        }
        out
    };
    if chosen.is_empty() {
        return Err(LoadError::NoShapes { at: Location::file(manifest_path), dir });
    }
    Ok(chosen)
}

fn read_shape(
    format: ShapeFormat,
    file: &Path,
    mesh: &ObjMesh,
    neutral_path: &Path,
) -> Result<Delta, LoadError> {
    Ok(match format {
        ShapeFormat::Obj => {
            let positions = obj::read_positions_matching(file, mesh, neutral_path)?;
            Delta::auto(
                positions
                    .iter()
                    .zip(&mesh.positions)
                    .map(|(p, b)| [p[0] - b[0], p[1] - b[1], p[2] - b[2]])
                    .collect(),
            )
        }
        ShapeFormat::Target => {
            Delta::from_pairs(read_target(file, mesh.positions.len())?, mesh.positions.len())
        }
        // Never listed as files (`list_shape_files` refuses the format).
        ShapeFormat::Gltf => {
            return Err(LoadError::Manifest {
                at: Location::file(file),
                message: "glTF morph targets are read with their mesh".into(),
            })
        }
    })
}

/// Builds a rig over all of `mesh`'s vertices from the faces `keep_face` accepts, triangulated by
/// fans; UVs are attached when every kept corner has one.
pub fn rig_from_obj(
    mesh: &ObjMesh,
    keep_face: impl Fn(usize) -> bool,
    shapes: Vec<Shape>,
    name: String,
) -> Result<Rig, crate::RigError> {
    let mut triangles = Vec::new();
    let mut uv_triangles = Vec::new();
    let mut has_uvs = !mesh.texcoords.is_empty();
    for f in (0..mesh.face_count()).filter(|&f| keep_face(f)) {
        obj::fan(mesh.face(f), |t| triangles.push(t));
        let uvs = mesh.face_uvs(f);
        has_uvs &= !uvs.contains(&NO_UV);
        obj::fan(uvs, |t| uv_triangles.push(t));
    }
    if triangles.is_empty() {
        return Err(crate::RigError::EmptyRegion);
    }
    let rig = Rig::new(name, mesh.positions.clone(), triangles, shapes)?;
    if has_uvs {
        rig.with_uvs(Uvs { coords: mesh.texcoords.clone(), triangles: uv_triangles })
    } else {
        Ok(rig)
    }
}

/// Loads an ICT-FaceKit-style set: a neutral OBJ and one full-position OBJ per shape, named by
/// file stem. No region is applied.
pub fn load_obj_set(neutral: &Path, shapes: &[PathBuf]) -> Result<Rig, LoadError> {
    let stem = |p: &Path| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let mesh = obj::read_obj(neutral)?;
    let deltas: Vec<Delta> = shapes
        .par_iter()
        .map(|f| read_shape(ShapeFormat::Obj, f, &mesh, neutral))
        .collect::<Result<_, _>>()?;
    named_rig(&mesh, neutral, shapes, deltas, |_| true, stem(neutral))
}

/// Loads a MakeHuman base OBJ and `.target(.gz)` files; faces in `helper-*` and `joint-*` groups
/// (fitting helpers that must not be rendered) are left out, and so are the vertices only they use.
pub fn load_makehuman(base_obj: &Path, targets: &[PathBuf]) -> Result<Rig, LoadError> {
    let mesh = obj::read_obj(base_obj)?;
    let deltas: Vec<Delta> = targets
        .par_iter()
        .map(|f| read_shape(ShapeFormat::Target, f, &mesh, base_obj))
        .collect::<Result<_, _>>()?;
    let render = |f: usize| {
        let g = &mesh.groups[mesh.face_group[f] as usize];
        !(g.starts_with("helper-") || g.starts_with("joint-"))
    };
    let rig = named_rig(&mesh, base_obj, targets, deltas, render, "makehuman".into())?;
    Ok(rig.crop(&vec![true; rig.vertex_count()])?)
}

fn named_rig(
    mesh: &ObjMesh,
    neutral: &Path,
    files: &[PathBuf],
    deltas: Vec<Delta>,
    keep_face: impl Fn(usize) -> bool,
    name: String,
) -> Result<Rig, LoadError> {
    let mut shapes: Vec<Shape> = Vec::new();
    for (file, delta) in files.iter().zip(deltas) {
        let file_name = file.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let name = file_name
            .trim_end_matches(".gz")
            .trim_end_matches(".target")
            .trim_end_matches(".obj")
            .to_string();
        if shapes.iter().any(|s| s.name == name) {
            return Err(LoadError::DuplicateShape { at: Location::file(file), name });
        }
        shapes.push(Shape { name, delta });
    }
    rig_from_obj(mesh, keep_face, shapes, name).map_err(|e| match e {
        crate::RigError::EmptyRegion => LoadError::EmptyRegion { at: Location::file(neutral) },
        e => e.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs() {
        assert!(glob_match("helper-*", "helper-tights"));
        assert!(!glob_match("helper-*", "body"));
        assert!(glob_match("*", ""));
        assert!(glob_match("eye*Up*", "eyeLookUp_L"));
        assert!(!glob_match("a*a", "a"));
        assert!(glob_match("body", "body"));
    }

    #[test]
    fn ranges() {
        assert_eq!(parse_range("0..=9408"), Some((0, 9409)));
        assert_eq!(parse_range("3..7"), Some((3, 7)));
        assert_eq!(parse_range("7..3"), None);
        assert_eq!(parse_range("x..3"), None);
    }

    #[test]
    fn manifest_errors_name_the_line() {
        let err = Manifest::parse("name = \"x\"\n[mesh]\nobj = 3\n", Path::new("rig.toml")).unwrap_err();
        assert!(err.to_string().starts_with("rig.toml:3:"), "{err}");
        let err = Manifest::parse("[mesh]\nobj = \"a.obj\"\nbogus = 1\n", Path::new("r.toml")).unwrap_err();
        assert!(err.to_string().contains("r.toml:3"), "{err}");
    }
}
