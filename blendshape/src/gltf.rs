//! glTF 2.0 characters: a mesh with morph targets read as a [`Rig`] ([`load_gltf`]), any rig
//! written as a GLB with named morph targets and optionally a take as a morph-weight animation
//! ([`write_glb`]), and a take added to an existing GLB with everything else in it kept
//! ([`add_animation_to_glb`]).
//!
//! Reading: one mesh by name, or the one with the most morph targets with every other mesh that
//! moves with it (targets of the same names; in a VRM avatar, meshes its expressions bind) after
//! it, a shape of one name moving each mesh that has it; each mesh's primitives merged
//! with their index spaces offset, the world transform of the first node that uses it applied
//! (positions as points, morph offsets as vectors) — or, for a skinned node, whose own transform
//! the spec says is ignored, its skin at the scene's pose (each vertex through its joints'
//! world transforms and inverse bind matrices, by its weights) — morph-target POSITION offsets from dense or
//! sparse accessors, target names from `mesh.extras.targetNames` (Blender's, three.js's and VRM's
//! convention) or the first primitive's (UniVRM's; `target_N` otherwise), triangles from indexed or non-indexed primitives, UVs
//! (set 0, flipped to the bottom-up v the OBJ reader gives) when every primitive has them.
//! Every accessor is bounds-checked against its buffer before it is read; glTF's unit is the
//! metre.
//!
//! ```
//! use blendshape::{gltf, procedural};
//!
//! let ben = procedural::builtin("ben").unwrap().rig;
//! let dir = std::env::temp_dir().join(format!("gltf-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let path = dir.join("ben.glb");
//! gltf::write_glb(&ben, None, &path).unwrap();
//! let back = gltf::load_gltf(&path, None).unwrap();
//! assert_eq!(back.shape_names().collect::<Vec<_>>(), ben.shape_names().collect::<Vec<_>>());
//! # std::fs::remove_dir_all(dir).unwrap();
//! ```

use crate::animation::Animation;
use crate::error::{LoadError, Location};
use crate::rig::{Delta, Rig, Shape, Units, Uvs};
use base64::Engine;
use gltf::accessor::{DataType, Dimensions};
use serde_json::{json, Value};
use std::path::Path;

/// The most vertices, indices or morph targets a glTF mesh may have here (checked before any
/// accessor is read).
pub const MAX_GLTF_ELEMENTS: usize = 1 << 24;

/// Element types read: float positions and offsets, unsigned indices, UVs as the spec allows.
const VEC3_F32: &[(DataType, Dimensions)] = &[(DataType::F32, Dimensions::Vec3)];
/// What positions and morph target offsets may be stored as in a file that requires
/// `KHR_mesh_quantization`: floats, or 8- or 16-bit integers (normalized or not).
const VEC3_QUANTIZED: &[(DataType, Dimensions)] = &[
    (DataType::F32, Dimensions::Vec3),
    (DataType::I8, Dimensions::Vec3),
    (DataType::U8, Dimensions::Vec3),
    (DataType::I16, Dimensions::Vec3),
    (DataType::U16, Dimensions::Vec3),
];
/// The extension that lets positions, offsets and texture coordinates be stored as integers:
/// this reader reads it.
const QUANTIZATION: &str = "KHR_mesh_quantization";
/// Mesh compression this reader does not decode (meshopt's, [`crate::meshopt`], it does).
const DRACO: &str = "KHR_draco_mesh_compression";
const INDICES: &[(DataType, Dimensions)] = &[
    (DataType::U8, Dimensions::Scalar),
    (DataType::U16, Dimensions::Scalar),
    (DataType::U32, Dimensions::Scalar),
];
const MAT4_F32: &[(DataType, Dimensions)] = &[(DataType::F32, Dimensions::Mat4)];
const JOINTS: &[(DataType, Dimensions)] =
    &[(DataType::U8, Dimensions::Vec4), (DataType::U16, Dimensions::Vec4)];
const WEIGHTS: &[(DataType, Dimensions)] =
    &[(DataType::F32, Dimensions::Vec4), (DataType::U8, Dimensions::Vec4), (DataType::U16, Dimensions::Vec4)];
const TEXCOORDS: &[(DataType, Dimensions)] =
    &[(DataType::F32, Dimensions::Vec2), (DataType::U8, Dimensions::Vec2), (DataType::U16, Dimensions::Vec2)];

fn err(path: &Path, message: impl Into<String>) -> LoadError {
    LoadError::Gltf { at: Location::file(path), message: message.into() }
}

/// A mesh in a glTF file, as `inspect` lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct GltfMesh {
    /// The mesh's name (`mesh_N` when it has none).
    pub name: String,
    /// Vertices over all its primitives.
    pub vertices: usize,
    /// Its morph targets' names.
    pub targets: Vec<String>,
    /// Whether it is part of the rig the file reads as ([`load_gltf`] without a mesh named).
    pub in_rig: bool,
}

/// A parsed glTF file with its buffers loaded.
struct Document {
    gltf: gltf::Document,
    buffers: Vec<Vec<u8>>,
    /// Whether the file requires `KHR_mesh_quantization` (integer positions and offsets).
    quantized: bool,
    /// The file's JSON as written (the `gltf` crate keeps no extension it does not know).
    json: Value,
}

/// The glTF validation errors of `document`, less the one `gltf` reports for an extension it
/// does not know but this reader reads ([`QUANTIZATION`]).
fn validation_errors(document: &gltf::Document) -> Vec<(gltf::json::Path, gltf::json::validation::Error)> {
    use gltf::json::validation::{Error, Validate};
    let json = document.as_json();
    let mut errors = Vec::new();
    json.validate(json, gltf::json::Path::new, &mut |path, error| {
        let path = path();
        let read_here = matches!(error, Error::Unsupported)
            && path.as_str().starts_with("extensionsRequired")
            && (path.as_str().contains(QUANTIZATION) || path.as_str().contains(crate::meshopt::EXTENSION));
        // An accessor with neither a buffer view nor sparse values is all zeros, as the spec
        // says (`read_vec3`); the crate's validation calls its view missing.
        let zeros = matches!(error, Error::Missing)
            && path.as_str().starts_with("accessors[")
            && path.as_str().ends_with("].bufferView");
        if !read_here && !zeros {
            errors.push((path, error));
        }
    });
    errors
}

fn open(path: &Path) -> Result<Document, LoadError> {
    let bytes = crate::fsutil::read_file(path)
        .map_err(|source| LoadError::Io { at: Location::file(path), source })?;
    let (quantized, json) = check_json(path, &bytes)?;
    // The parser's validation is third-party code: a panic left in it is this file's error too.
    let parsed = std::panic::catch_unwind(|| {
        let gltf = gltf::Gltf::from_slice_without_validation(&bytes)?;
        let errors = validation_errors(&gltf.document);
        if errors.is_empty() {
            Ok(gltf)
        } else {
            Err(gltf::Error::Validation(errors))
        }
    })
    .map_err(|_| err(path, "the glTF parser failed on this file (malformed JSON structure)"))?;
    let gltf::Gltf { document, blob } =
        parsed.map_err(|e| err(path, format!("not a valid glTF 2.0 file: {e}")))?;
    let mut buffers = Vec::new();
    for buffer in document.buffers() {
        let at = || format!("buffer {}", buffer.index());
        // A meshopt fallback buffer holds no data: its views are decoded into it below.
        if crate::meshopt::is_fallback(&json, buffer.index()) {
            buffers.push(Vec::new());
            continue;
        }
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => blob
                .clone()
                .ok_or_else(|| err(path, format!("{}: refers to a GLB binary chunk the file lacks", at())))?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                let (_, data) = uri.split_once(";base64,").ok_or_else(|| {
                    err(path, format!("{}: a data URI must be base64 (`data:…;base64,…`)", at()))
                })?;
                base64::engine::general_purpose::STANDARD
                    .decode(data)
                    .map_err(|e| err(path, format!("{}: bad base64 data: {e}", at())))?
            }
            gltf::buffer::Source::Uri(uri) => {
                let file = file_beside(path, uri, &at())?;
                crate::fsutil::read_file(&file).map_err(|e| {
                    err(path, format!("{} is the file {}, which cannot be read: {e}", at(), file.display()))
                })?
            }
        };
        if data.len() < buffer.length() {
            return Err(err(
                path,
                format!(
                    "{}: holds {} bytes, the file says {} (missing or truncated buffer)",
                    at(),
                    data.len(),
                    buffer.length()
                ),
            ));
        }
        buffers.push(data);
    }
    crate::meshopt::decode_views(&json, &mut buffers).map_err(|message| err(path, message))?;
    Ok(Document { gltf: document, buffers, quantized, json })
}

/// The file a glTF at `path` names by `uri` (`what` says which buffer or image): one beside it
/// or below its folder, never a URL, an absolute path or one that climbs out.
fn file_beside(path: &Path, uri: &str, what: &str) -> Result<std::path::PathBuf, LoadError> {
    if uri.contains("://") || uri.starts_with('/') || uri.split(['/', '\\']).any(|p| p == "..") {
        return Err(err(path, format!("{what}: `{uri}` is not a file beside the glTF")));
    }
    Ok(path.parent().unwrap_or(Path::new(".")).join(uri.replace("%20", " ")))
}

/// Every file that reading `path` as a glTF reads: the file itself, and the buffers and images
/// it keeps in files beside it (a command must not write over any of them).
pub fn input_files(path: &Path) -> Result<Vec<std::path::PathBuf>, LoadError> {
    let bytes = crate::fsutil::read_file(path)
        .map_err(|source| LoadError::Io { at: Location::file(path), source })?;
    let (_, json) = check_json(path, &bytes)?;
    let mut files = vec![path.to_path_buf()];
    for (kind, list) in [("buffer", &json["buffers"]), ("image", &json["images"])] {
        for (i, item) in list.as_array().into_iter().flatten().enumerate() {
            if let Some(uri) = item["uri"].as_str().filter(|u| !u.starts_with("data:")) {
                files.push(file_beside(path, uri, &format!("{kind} {i}"))?);
            }
        }
    }
    Ok(files)
}

/// What must be checked in a file's JSON before the parser sees it; returns whether the file
/// requires [`QUANTIZATION`]. Compressed meshes are refused by name (the parser would report
/// every compressed accessor's missing data first), and `gltf-json` 1.4 indexes a primitive's
/// POSITION accessor before checking that it exists (found by fuzzing).
fn check_json(path: &Path, bytes: &[u8]) -> Result<(bool, Value), LoadError> {
    let version_1 = |what: &str| {
        err(
            path,
            format!(
                "{what}: a glTF 1.0 file, which this reader does not read (glTF 2.0 replaced it in 2017): \
                 convert it to glTF 2.0 first (Blender's glTF import and export, or `assimp export IN OUT.glb`)"
            ),
        )
    };
    if bytes.starts_with(b"glTF") && bytes.get(4..8) == Some(&1u32.to_le_bytes()[..]) {
        return Err(version_1("GLB container version 1"));
    }
    let json = if bytes.starts_with(b"glTF") {
        match gltf::binary::Glb::from_slice(bytes) {
            Ok(glb) => glb.json.into_owned(),
            Err(_) => return Ok((false, Value::Null)), // the parser reports the container's fault
        }
    } else {
        bytes.to_vec()
    };
    let Ok(root) = serde_json::from_slice::<Value>(&json) else { return Ok((false, Value::Null)) };
    let version = &root["asset"]["version"];
    let major = version.as_str().and_then(|v| v.split('.').next()?.parse::<u64>().ok()).or(version.as_u64());
    if major == Some(1) {
        return Err(version_1(&format!("asset.version {version}")));
    }
    let required: Vec<&str> =
        root["extensionsRequired"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
    if required.contains(&DRACO) {
        return Err(err(
            path,
            format!(
                "its meshes are compressed with {DRACO}, which this reader does not decode: export it \
                 again without Draco, or convert it to meshopt compression, which is read \
                 (`npx @gltf-transform/cli meshopt IN.glb OUT.glb`)"
            ),
        ));
    }
    let accessors = root["accessors"].as_array().map_or(0, Vec::len);
    for (m, mesh) in root["meshes"].as_array().into_iter().flatten().enumerate() {
        for (p, primitive) in mesh["primitives"].as_array().into_iter().flatten().enumerate() {
            let position = &primitive["attributes"]["POSITION"];
            if !position.is_null() && position.as_u64().is_none_or(|i| i as usize >= accessors) {
                return Err(err(
                    path,
                    format!("mesh {m}, primitive {p}: POSITION accessor {position} does not exist ({accessors} accessors)"),
                ));
            }
        }
    }
    let quantized = required.contains(&QUANTIZATION);
    Ok((quantized, root))
}

/// The VRM expressions of a parsed file, `None` if it is not a VRM.
fn vrm_expressions(path: &Path, doc: &Document) -> Result<Option<crate::vrm::Expressions>, LoadError> {
    let meshes: Vec<gltf::Mesh> = doc.gltf.meshes().collect();
    crate::vrm::Expressions::of_json(
        &doc.json,
        |node| doc.gltf.nodes().nth(node).and_then(|n| n.mesh()).map(|m| m.index()),
        |mesh| meshes.get(mesh).map(|m| m.primitives().next().map_or(0, |p| p.morph_targets().len())),
    )
    .map_err(|message| err(path, message))
}

fn mesh_name(mesh: &gltf::Mesh) -> String {
    mesh.name().map(str::to_string).unwrap_or_else(|| format!("mesh_{}", mesh.index()))
}

/// The target names list a mesh carries, and where: its `extras.targetNames`, else its first
/// primitive's that has one.
fn listed_target_names(mesh: &gltf::Mesh) -> Option<(Value, String)> {
    let listed = |extras: &gltf::json::Extras| -> Option<Value> {
        extras
            .as_ref()
            .and_then(|raw| serde_json::from_str::<Value>(raw.get()).ok())
            .and_then(|v| v.get("targetNames").cloned())
    };
    listed(mesh.extras()).map(|names| (names, "extras.targetNames".to_string())).or_else(|| {
        mesh.primitives().find_map(|p| {
            listed(p.extras()).map(|names| (names, format!("primitive {} extras.targetNames", p.index())))
        })
    })
}

/// A mesh's morph target names: `mesh.extras.targetNames` (Blender, three.js, VRM), else the
/// first primitive's `extras.targetNames` (some exporters put them there); `target_N` when
/// neither names them. A list that does not name every target, one for one, is an error: its
/// names could not be matched to the targets they belong to.
fn target_names(path: &Path, mesh: &gltf::Mesh, count: usize) -> Result<Vec<String>, LoadError> {
    let Some((names, at)) = listed_target_names(mesh) else {
        return Ok((0..count).map(|i| format!("target_{i}")).collect());
    };
    let bad = |what: String| err(path, format!("mesh `{}`: {at} {what}", mesh_name(mesh)));
    let names: Vec<String> =
        serde_json::from_value(names).map_err(|_| bad("is not a list of names".to_string()))?;
    if names.len() != count {
        return Err(bad(format!("names {} morph targets, the mesh has {count}", names.len())));
    }
    Ok(names)
}

/// Checks that `accessor` (and its sparse parts) lies inside its buffer views and buffers, so
/// the readers that follow cannot run past them.
fn check_accessor(
    path: &Path,
    doc: &Document,
    accessor: &gltf::Accessor,
    what: &str,
    allowed: &[(DataType, Dimensions)],
) -> Result<(), LoadError> {
    let bad = |message: String| err(path, format!("{what} (accessor {}): {message}", accessor.index()));
    if !allowed.contains(&(accessor.data_type(), accessor.dimensions())) {
        return Err(bad(format!(
            "{:?} {:?} elements, not one of {allowed:?}",
            accessor.data_type(),
            accessor.dimensions()
        )));
    }
    let count = accessor.count();
    if count == 0 || count > MAX_GLTF_ELEMENTS {
        return Err(bad(format!("{count} elements (1 to {MAX_GLTF_ELEMENTS} are read)")));
    }
    let element = accessor.size();
    let inside =
        |view: gltf::buffer::View, offset: usize, count: usize, element: usize| -> Result<(), LoadError> {
            let stride = view.stride().unwrap_or(element);
            stride
                .checked_mul(count - 1)
                .and_then(|s| s.checked_add(element))
                .and_then(|s| s.checked_add(offset))
                .filter(|&end| end <= view.length())
                .ok_or_else(|| {
                    bad(format!("runs past its buffer view {} ({} bytes)", view.index(), view.length()))
                })?;
            let buffer = &doc.buffers[view.buffer().index()];
            if view.offset().checked_add(view.length()).is_none_or(|e| e > buffer.len()) {
                return Err(bad(format!(
                    "buffer view {} runs past buffer {}",
                    view.index(),
                    view.buffer().index()
                )));
            }
            if stride < element {
                return Err(bad(format!("byte stride {stride} is under the element size {element}")));
            }
            Ok(())
        };
    if let Some(view) = accessor.view() {
        inside(view, accessor.offset(), count, element)?;
    }
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        if n == 0 || n > count {
            return Err(bad(format!("sparse count {n} for {count} elements")));
        }
        let index_size = match sparse.indices().index_type() {
            gltf::accessor::sparse::IndexType::U8 => 1,
            gltf::accessor::sparse::IndexType::U16 => 2,
            gltf::accessor::sparse::IndexType::U32 => 4,
        };
        inside(sparse.indices().view(), sparse.indices().offset(), n, index_size)?;
        inside(sparse.values().view(), sparse.values().offset(), n, element)?;
        // The spec asks for strictly increasing indices inside the accessor; a reader would drop
        // or repeat the others silently, moving the wrong vertices.
        let view = sparse.indices().view();
        let start = view.offset() + sparse.indices().offset();
        let bytes = &doc.buffers[view.buffer().index()][start..start + n * index_size];
        let mut previous: Option<u64> = None;
        for (i, chunk) in bytes.chunks_exact(index_size).enumerate() {
            let index = chunk.iter().rev().fold(0u64, |v, &b| (v << 8) | b as u64);
            if index >= count as u64 {
                return Err(bad(format!("sparse index {i} is {index}, past its {count} elements")));
            }
            if previous.is_some_and(|p| index <= p) {
                return Err(bad(format!(
                    "sparse index {i} is {index} after {}: sparse indices must increase strictly",
                    previous.unwrap_or_default()
                )));
            }
            previous = Some(index);
        }
    }
    Ok(())
}

/// The elements of a checked 3-component accessor as floats: stored as floats, or, under
/// [`QUANTIZATION`], as 8- or 16-bit integers, normalized to [-1, 1] / [0, 1] where the
/// accessor says so and taken as they are where it does not (the node's transform scales them).
fn read_vec3<'a, 's, F>(accessor: &gltf::Accessor<'a>, buffers: F) -> Option<Vec<[f32; 3]>>
where
    F: Clone + Fn(gltf::Buffer<'a>) -> Option<&'s [u8]>,
{
    fn read<'a, 's, T, F>(
        accessor: &gltf::Accessor<'a>,
        buffers: F,
        to: impl Fn(T) -> f32,
    ) -> Option<Vec<[f32; 3]>>
    where
        T: Copy,
        [T; 3]: gltf::accessor::Item,
        F: Clone + Fn(gltf::Buffer<'a>) -> Option<&'s [u8]>,
    {
        Some(gltf::accessor::Iter::<[T; 3]>::new(accessor.clone(), buffers)?.map(|v| v.map(&to)).collect())
    }
    if accessor.view().is_none() && accessor.sparse().is_none() {
        // The spec's zeros (its count was checked against the elements the file holds).
        return Some(vec![[0.0; 3]; accessor.count()]);
    }
    let normalized = accessor.normalized();
    // The spec's decoding of normalized integers (signed ones clamp at -1).
    let scale = |c: f32, max: f32| if normalized { (c / max).max(-1.0) } else { c };
    match accessor.data_type() {
        DataType::F32 => read::<f32, _>(accessor, buffers, |c| c),
        DataType::I8 => read::<i8, _>(accessor, buffers, |c| scale(c as f32, 127.0)),
        DataType::U8 => read::<u8, _>(accessor, buffers, |c| scale(c as f32, 255.0)),
        DataType::I16 => read::<i16, _>(accessor, buffers, |c| scale(c as f32, 32767.0)),
        DataType::U16 => read::<u16, _>(accessor, buffers, |c| scale(c as f32, 65535.0)),
        DataType::U32 => None,
    }
}

/// The meshes of a glTF file, with their vertex counts and morph target names.
pub fn list_meshes(path: &Path) -> Result<Vec<GltfMesh>, LoadError> {
    let doc = open(path)?;
    let vrm = vrm_expressions(path, &doc)?;
    let in_rig: Vec<usize> = match doc.gltf.meshes().next() {
        Some(_) => rig_meshes(path, &doc, None, vrm.as_ref())?.iter().map(|(m, _)| m.index()).collect(),
        None => Vec::new(),
    };
    doc.gltf
        .meshes()
        .map(|mesh| {
            let targets = mesh.primitives().next().map_or(0, |p| p.morph_targets().len());
            let vertices =
                mesh.primitives().filter_map(|p| p.get(&gltf::Semantic::Positions).map(|a| a.count())).sum();
            Ok(GltfMesh {
                name: mesh_name(&mesh),
                vertices,
                targets: target_names(path, &mesh, targets)?,
                in_rig: in_rig.contains(&mesh.index()),
            })
        })
        .collect()
}

/// World transforms of the nodes, found by walking every scene from its roots.
fn world_transforms(doc: &gltf::Document) -> Vec<Option<glam::Mat4>> {
    fn walk(node: gltf::Node, parent: glam::Mat4, out: &mut Vec<Option<glam::Mat4>>, depth: usize) {
        if depth > 256 || out[node.index()].is_some() {
            return;
        }
        let world = parent * glam::Mat4::from_cols_array_2d(&node.transform().matrix());
        out[node.index()] = Some(world);
        for child in node.children() {
            walk(child, world, out, depth + 1);
        }
    }
    let mut out = vec![None; doc.nodes().len()];
    for scene in doc.default_scene().into_iter().chain(doc.scenes()) {
        for node in scene.nodes() {
            walk(node, glam::Mat4::IDENTITY, &mut out, 0);
        }
    }
    out
}

/// A skin's joint matrices at the scene's pose: each joint's world transform times its inverse
/// bind matrix (identity where the skin gives none).
fn joint_matrices(
    path: &Path,
    doc: &Document,
    skin: &gltf::Skin,
    transforms: &[Option<glam::Mat4>],
) -> Result<Vec<glam::Mat4>, LoadError> {
    let at = format!("skin {}", skin.index());
    let joints: Vec<gltf::Node> = skin.joints().collect();
    if joints.is_empty() || joints.len() > MAX_GLTF_ELEMENTS {
        return Err(err(path, format!("{at}: {} joints", joints.len())));
    }
    let inverse_binds: Vec<glam::Mat4> = match skin.inverse_bind_matrices() {
        Some(accessor) => {
            check_accessor(path, doc, &accessor, &format!("{at}, inverseBindMatrices"), MAT4_F32)?;
            if accessor.count() < joints.len() {
                return Err(err(
                    path,
                    format!("{at}: {} inverse bind matrices for {} joints", accessor.count(), joints.len()),
                ));
            }
            let buffers = |b: gltf::Buffer| doc.buffers.get(b.index()).map(Vec::as_slice);
            gltf::accessor::Iter::<[[f32; 4]; 4]>::new(accessor.clone(), buffers)
                .ok_or_else(|| {
                    err(
                        path,
                        format!("{at}: inverseBindMatrices accessor {} is not readable", accessor.index()),
                    )
                })?
                .map(|m| glam::Mat4::from_cols_array_2d(&m))
                .collect()
        }
        None => vec![glam::Mat4::IDENTITY; joints.len()],
    };
    joints
        .iter()
        .zip(&inverse_binds)
        .map(|(joint, inverse_bind)| {
            let world = transforms[joint.index()]
                .ok_or_else(|| err(path, format!("{at}: joint node {} is in no scene", joint.index())))?;
            let m = world * *inverse_bind;
            if !m.is_finite() {
                return Err(err(
                    path,
                    format!("{at}: joint node {} has a non-finite transform", joint.index()),
                ));
            }
            Ok(m)
        })
        .collect()
}

/// Each of a skinned primitive's `n` vertices' transforms: its joints' matrices (`joints`)
/// blended by its weights (every `JOINTS_n` / `WEIGHTS_n` set the primitive has; the weights
/// divided by their sum).
fn skinned(
    path: &Path,
    doc: &Document,
    primitive: &gltf::Primitive,
    at: &str,
    joints: &[glam::Mat4],
    n: usize,
) -> Result<Vec<glam::Mat4>, LoadError> {
    let buffers = |b: gltf::Buffer| doc.buffers.get(b.index()).map(Vec::as_slice);
    let reader = primitive.reader(buffers);
    let mut blended = vec![glam::Mat4::ZERO; n];
    let mut sums = vec![0.0f32; n];
    let mut set = 0;
    while let (Some(joint_accessor), Some(weight_accessor)) =
        (primitive.get(&gltf::Semantic::Joints(set)), primitive.get(&gltf::Semantic::Weights(set)))
    {
        check_accessor(path, doc, &joint_accessor, &format!("{at}, JOINTS_{set}"), JOINTS)?;
        check_accessor(path, doc, &weight_accessor, &format!("{at}, WEIGHTS_{set}"), WEIGHTS)?;
        let ids: Vec<[u16; 4]> = reader.read_joints(set).map(|j| j.into_u16().collect()).unwrap_or_default();
        let weights: Vec<[f32; 4]> =
            reader.read_weights(set).map(|w| w.into_f32().collect()).unwrap_or_default();
        if ids.len() != n || weights.len() != n {
            return Err(err(
                path,
                format!("{at}: JOINTS_{set} / WEIGHTS_{set} do not give one entry per vertex"),
            ));
        }
        for (v, (ids, weights)) in ids.iter().zip(&weights).enumerate() {
            for (&j, &w) in ids.iter().zip(weights) {
                if !(w.is_finite() && w >= 0.0) {
                    return Err(err(path, format!("{at}: WEIGHTS_{set}: vertex {v} has weight {w}")));
                }
                if w > 0.0 {
                    let m = joints.get(j as usize).ok_or_else(|| {
                        err(
                            path,
                            format!("{at}: JOINTS_{set}: vertex {v} names joint {j} of {}", joints.len()),
                        )
                    })?;
                    blended[v] += *m * w;
                    sums[v] += w;
                }
            }
        }
        set += 1;
    }
    if set == 0 {
        return Err(err(
            path,
            format!("{at}: the node has a skin but the primitive no JOINTS_0 / WEIGHTS_0"),
        ));
    }
    blended
        .into_iter()
        .zip(sums)
        .enumerate()
        .map(|(v, (m, sum))| {
            if sum > 0.0 {
                Ok(m * (1.0 / sum))
            } else {
                Err(err(path, format!("{at}: vertex {v} has no joint weight")))
            }
        })
        .collect()
}

/// One glTF mesh as read: its primitives merged, placed in the world (or at its skin's pose).
struct MeshData {
    /// The glTF mesh's index.
    index: usize,
    name: String,
    neutral: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    /// Per-vertex texture coordinates, when every primitive has readable ones.
    uvs: Option<Vec<[f32; 2]>>,
    /// Each morph target's offsets, per vertex.
    offsets: Vec<Vec<[f32; 3]>>,
}

/// Reads a glTF file (`.gltf` with its buffers, or `.glb`) as a rig: mesh `mesh_name_wanted`
/// alone, or without a name the mesh with the most morph targets merged with every other mesh
/// that moves with it — one with morph targets of the same names (teeth, tongue, lashes), or, in
/// a VRM avatar, one its expressions bind. Shapes of one name across meshes are one shape. See
/// the module docs for what is read.
pub fn load_gltf(path: &Path, mesh_name_wanted: Option<&str>) -> Result<Rig, LoadError> {
    let doc = open(path)?;
    let transforms = world_transforms(&doc.gltf);
    let vrm = vrm_expressions(path, &doc)?;
    let parts = rig_meshes(path, &doc, mesh_name_wanted, vrm.as_ref())?
        .into_iter()
        .map(|(mesh, names)| Ok((read_mesh(path, &doc, &mesh, &transforms)?, names)))
        .collect::<Result<Vec<_>, LoadError>>()?;
    let total: usize = parts.iter().map(|(m, _)| m.neutral.len()).sum();
    if total > MAX_GLTF_ELEMENTS {
        return Err(err(path, format!("its face's meshes have more than {MAX_GLTF_ELEMENTS} vertices")));
    }
    // The meshes one after another: each one's vertices from `base`.
    let (mut neutral, mut triangles, mut uvs) = (Vec::new(), Vec::new(), Some(Vec::new()));
    let mut bases = Vec::new();
    for (mesh, _) in &parts {
        let base = neutral.len();
        bases.push(base);
        neutral.extend_from_slice(&mesh.neutral);
        triangles.extend(mesh.triangles.iter().map(|t| t.map(|i| i + base as u32)));
        uvs = match (uvs, &mesh.uvs) {
            (Some(mut list), Some(coords)) => {
                list.extend_from_slice(coords);
                Some(list)
            }
            _ => None,
        };
    }
    // `offsets` of one mesh's target added into a shape over every merged vertex.
    let add = |mix: &mut [[f32; 3]], part: usize, offsets: &[[f32; 3]], weight: f32| {
        for (m, d) in mix[bases[part]..].iter_mut().zip(offsets) {
            for i in 0..3 {
                m[i] += weight * d[i];
            }
        }
    };
    let shapes: Vec<Shape> = match &vrm {
        // A VRM avatar's shapes are its expressions: each the mix of its binds on these meshes.
        Some(vrm) => vrm
            .list
            .iter()
            .filter_map(|e| {
                let mut mix = vec![[0.0f32; 3]; neutral.len()];
                for b in &e.binds {
                    if let Some(part) = parts.iter().position(|(m, _)| m.index == b.mesh) {
                        add(&mut mix, part, &parts[part].0.offsets[b.target], b.weight);
                    }
                }
                // An expression that moves no vertex of these meshes (`neutral`, one of only
                // other meshes or materials) is no shape.
                mix.iter()
                    .flatten()
                    .any(|&c| c != 0.0)
                    .then(|| Shape { name: e.name.clone(), delta: Delta::auto(mix) })
            })
            .collect(),
        None => {
            // The main mesh's names in its order, then the others' new ones in theirs.
            let mut names: Vec<&String> = Vec::new();
            for name in parts.iter().flat_map(|(_, n)| n) {
                if !names.contains(&name) {
                    names.push(name);
                }
            }
            names
                .into_iter()
                .map(|name| {
                    let mut mix = vec![[0.0f32; 3]; neutral.len()];
                    for (part, (mesh, mesh_names)) in parts.iter().enumerate() {
                        if let Some(t) = mesh_names.iter().position(|n| n == name) {
                            add(&mut mix, part, &mesh.offsets[t], 1.0);
                        }
                    }
                    Shape { name: name.clone(), delta: Delta::auto(mix) }
                })
                .collect()
        }
    };
    let corner_triangles = triangles.clone();
    let rig = Rig::new(parts[0].0.name.clone(), neutral, triangles, shapes)?.with_units(Units::Meters);
    match uvs {
        Some(coords) if !coords.is_empty() => Ok(rig.with_uvs(Uvs { coords, triangles: corner_triangles })?),
        _ => Ok(rig),
    }
}

/// The meshes [`load_gltf`] reads as the rig, each with its target names: mesh `wanted` alone,
/// or the mesh with the most morph targets first and after it every other that moves with it.
fn rig_meshes<'a>(
    path: &Path,
    doc: &'a Document,
    wanted: Option<&str>,
    vrm: Option<&crate::vrm::Expressions>,
) -> Result<Vec<(gltf::Mesh<'a>, Vec<String>)>, LoadError> {
    let meshes: Vec<gltf::Mesh> = doc.gltf.meshes().collect();
    let targets_of = |m: &gltf::Mesh| m.primitives().next().map_or(0, |p| p.morph_targets().len());
    let main = match wanted {
        Some(name) => meshes.iter().find(|m| mesh_name(m) == name).ok_or_else(|| {
            let names: Vec<String> = meshes.iter().map(mesh_name).collect();
            err(path, format!("no mesh `{name}` (meshes: {})", names.join(", ")))
        })?,
        None => meshes
            .iter()
            .max_by_key(|m| (targets_of(m), std::cmp::Reverse(m.index())))
            .ok_or_else(|| err(path, "the file has no mesh"))?,
    };
    let main_names = target_names(path, main, targets_of(main))?;
    let mut parts = vec![(main.clone(), main_names.clone())];
    if wanted.is_some() {
        return Ok(parts);
    }
    // Only names a file lists say what a target does (`target_0` of two meshes is not one motion).
    let main_listed = listed_target_names(main).is_some();
    for mesh in meshes.iter().filter(|m| m.index() != main.index() && targets_of(m) > 0) {
        let names = target_names(path, mesh, targets_of(mesh))?;
        let listed = main_listed && listed_target_names(mesh).is_some();
        let moves_with_the_face = match vrm {
            Some(vrm) => vrm.list.iter().flat_map(|e| &e.binds).any(|b| b.mesh == mesh.index()),
            None => listed && names.iter().any(|n| main_names.contains(n)),
        };
        if moves_with_the_face {
            parts.push((mesh.clone(), names));
        }
    }
    Ok(parts)
}

/// Reads one mesh: its primitives merged with their index spaces offset, at the world transform
/// of the first node that uses it or, for a skinned node, at its skin's pose.
fn read_mesh(
    path: &Path,
    doc: &Document,
    mesh: &gltf::Mesh,
    transforms: &[Option<glam::Mat4>],
) -> Result<MeshData, LoadError> {
    let name = mesh_name(mesh);
    let node = doc.gltf.nodes().find(|n| n.mesh().is_some_and(|m| m.index() == mesh.index()));
    let world = node.as_ref().and_then(|n| transforms[n.index()]).unwrap_or(glam::Mat4::IDENTITY);
    let skin =
        node.and_then(|n| n.skin()).map(|skin| joint_matrices(path, doc, &skin, transforms)).transpose()?;
    let buffers = |b: gltf::Buffer| doc.buffers.get(b.index()).map(Vec::as_slice);

    let target_count = mesh.primitives().next().map_or(0, |p| p.morph_targets().len());
    if target_count > MAX_GLTF_ELEMENTS {
        return Err(err(path, format!("mesh `{name}`: {target_count} morph targets")));
    }
    let (mut neutral, mut triangles, mut offsets) = (Vec::new(), Vec::new(), vec![Vec::new(); target_count]);
    let mut uvs: Option<Vec<[f32; 2]>> = Some(Vec::new());
    for primitive in mesh.primitives() {
        let at = format!("mesh `{name}`, primitive {}", primitive.index());
        if primitive.mode() != gltf::mesh::Mode::Triangles {
            return Err(err(path, format!("{at}: mode {:?}, only triangles are read", primitive.mode())));
        }
        if primitive.morph_targets().len() != target_count {
            return Err(err(
                path,
                format!(
                    "{at}: {} morph targets, the mesh's first primitive {target_count}",
                    primitive.morph_targets().len()
                ),
            ));
        }
        let positions = primitive
            .get(&gltf::Semantic::Positions)
            .ok_or_else(|| err(path, format!("{at}: no POSITION")))?;
        let vec3 = if doc.quantized { VEC3_QUANTIZED } else { VEC3_F32 };
        check_accessor(path, doc, &positions, &format!("{at}, POSITION"), vec3)?;
        // The mesh's size is read from its positions: they must be stored, so a file cannot
        // declare millions of vertices it does not hold (its morph targets' counts follow it).
        if positions.view().is_none() {
            return Err(err(
                path,
                format!(
                    "{at}: POSITION accessor {} has no bufferView: a mesh's positions must be stored",
                    positions.index()
                ),
            ));
        }
        let reader = primitive.reader(buffers);
        let base = neutral.len();
        let read = read_vec3(&positions, buffers).ok_or_else(|| {
            err(path, format!("{at}: POSITION accessor {} is not readable", positions.index()))
        })?;
        if read.len() != positions.count() {
            return Err(err(path, format!("{at}: POSITION accessor {} is not readable", positions.index())));
        }
        if let Some(v) = read.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(err(
                path,
                format!("{at}: POSITION accessor {}: vertex {v} is not finite", positions.index()),
            ));
        }
        let n = read.len();
        if base + n > MAX_GLTF_ELEMENTS {
            return Err(err(path, format!("mesh `{name}`: more than {MAX_GLTF_ELEMENTS} vertices")));
        }
        // Each vertex's transform: the node's, or its joints' blended by its weights.
        let placed: Vec<glam::Mat4> = match &skin {
            Some(joints) => skinned(path, doc, &primitive, &at, joints, n)?,
            None => vec![world; n],
        };
        neutral.extend(
            read.iter().zip(&placed).map(|(&p, m)| m.transform_point3(glam::Vec3::from(p)).to_array()),
        );
        let indices: Vec<u32> = match primitive.indices() {
            Some(accessor) => {
                check_accessor(path, doc, &accessor, &format!("{at}, indices"), INDICES)?;
                let indices: Vec<u32> = reader
                    .read_indices()
                    .ok_or_else(|| {
                        err(path, format!("{at}: indices accessor {} is not readable", accessor.index()))
                    })?
                    .into_u32()
                    .collect();
                if let Some(&i) = indices.iter().find(|&&i| i as usize >= n) {
                    return Err(err(
                        path,
                        format!("{at}: indices accessor {}: index {i} past {n} vertices", accessor.index()),
                    ));
                }
                indices
            }
            None => (0..n as u32).collect(),
        };
        if indices.len() % 3 != 0 {
            return Err(err(
                path,
                format!("{at}: {} indices is not a whole number of triangles", indices.len()),
            ));
        }
        triangles.extend(
            indices.chunks_exact(3).map(|t| [t[0] + base as u32, t[1] + base as u32, t[2] + base as u32]),
        );
        // Quantized texture coordinates may be signed or unnormalized, scaled by a texture
        // transform this reader does not apply: such a file's UVs are left out, not misread.
        let readable_uvs = |a: &gltf::Accessor| match a.data_type() {
            DataType::F32 => true,
            DataType::U8 | DataType::U16 => a.normalized(),
            _ => false,
        };
        match (uvs.as_mut(), primitive.get(&gltf::Semantic::TexCoords(0))) {
            (Some(_), Some(accessor)) if doc.quantized && !readable_uvs(&accessor) => uvs = None,
            (Some(list), Some(accessor)) => {
                check_accessor(path, doc, &accessor, &format!("{at}, TEXCOORD_0"), TEXCOORDS)?;
                let coords: Vec<[f32; 2]> = reader
                    .read_tex_coords(0)
                    .map(|c| c.into_f32().map(|[u, v]| [u, 1.0 - v]).collect())
                    .unwrap_or_default();
                if coords.len() != n {
                    uvs = None;
                } else {
                    list.extend(coords);
                }
            }
            _ => uvs = None,
        }
        for (t, target) in primitive.morph_targets().enumerate() {
            let deltas: Vec<[f32; 3]> = match target.positions() {
                Some(accessor) => {
                    check_accessor(path, doc, &accessor, &format!("{at}, morph target {t} POSITION"), vec3)?;
                    if accessor.count() != n {
                        return Err(err(
                            path,
                            format!(
                                "{at}: morph target {t} has {} offsets for {n} vertices",
                                accessor.count()
                            ),
                        ));
                    }
                    let read = read_vec3(&accessor, buffers).ok_or_else(|| {
                        err(
                            path,
                            format!("{at}: morph target {t}: accessor {} is not readable", accessor.index()),
                        )
                    })?;
                    if read.len() != n || read.iter().flatten().any(|c| !c.is_finite()) {
                        return Err(err(
                            path,
                            format!(
                                "{at}: morph target {t}: accessor {} has unreadable or non-finite offsets",
                                accessor.index()
                            ),
                        ));
                    }
                    read
                }
                None => vec![[0.0; 3]; n],
            };
            offsets[t].extend(
                deltas.iter().zip(&placed).map(|(&d, m)| m.transform_vector3(glam::Vec3::from(d)).to_array()),
            );
        }
    }
    Ok(MeshData { index: mesh.index(), name, neutral, triangles, uvs, offsets })
}

/// Binary data of a GLB being written, each piece 4-byte aligned.
#[derive(Default)]
struct Bin {
    bytes: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Bin {
    fn view(&mut self, data: &[u8], target: Option<u32>) -> usize {
        while self.bytes.len() % 4 != 0 {
            self.bytes.push(0);
        }
        let mut view = json!({ "buffer": 0, "byteOffset": self.bytes.len(), "byteLength": data.len() });
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.bytes.extend_from_slice(data);
        self.views.push(view);
        self.views.len() - 1
    }

    fn floats(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
        values.into_iter().flat_map(f32::to_le_bytes).collect()
    }

    fn vec3_bounds(points: &[[f32; 3]]) -> (Value, Value) {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in points {
            for c in 0..3 {
                lo[c] = lo[c].min(p[c]);
                hi[c] = hi[c].max(p[c]);
            }
        }
        (json!(lo), json!(hi))
    }

    /// A dense VEC3 float accessor with min and max.
    fn vec3(&mut self, points: &[[f32; 3]], target: Option<u32>) -> usize {
        let view = self.view(&Self::floats(points.iter().flatten().copied()), target);
        let (min, max) = Self::vec3_bounds(points);
        self.accessors.push(json!({
            "bufferView": view, "componentType": 5126, "count": points.len(), "type": "VEC3", "min": min, "max": max
        }));
        self.accessors.len() - 1
    }

    /// A morph target's offsets: sparse (no base view: zeros elsewhere) when the shape is stored
    /// sparse and moves something, dense otherwise.
    fn delta(&mut self, delta: &Delta, vertices: usize) -> usize {
        match delta {
            Delta::Sparse { indices, offsets } if !indices.is_empty() => {
                let mut all: Vec<[f32; 3]> = offsets.clone();
                if indices.len() < vertices {
                    all.push([0.0; 3]);
                }
                let (min, max) = Self::vec3_bounds(&all);
                let index_view =
                    self.view(&indices.iter().flat_map(|i| i.to_le_bytes()).collect::<Vec<u8>>(), None);
                let value_view = self.view(&Self::floats(offsets.iter().flatten().copied()), None);
                self.accessors.push(json!({
                    "componentType": 5126, "count": vertices, "type": "VEC3", "min": min, "max": max,
                    "sparse": {
                        "count": indices.len(),
                        "indices": { "bufferView": index_view, "componentType": 5125 },
                        "values": { "bufferView": value_view }
                    }
                }));
                self.accessors.len() - 1
            }
            other => self.vec3(&other.to_dense(vertices), Some(34962)),
        }
    }

    /// A morph-weight animation of `take` (whose channels are `targets`' names, in any order,
    /// plus others that are ignored) on node `node`: times, weights, a LINEAR sampler.
    /// A morph-weight animation `name` of `node`: `weights` (frame-major, `targets` per frame)
    /// at `take`'s frame times.
    fn animation(
        &mut self,
        take: &Animation,
        name: &str,
        weights: Vec<f32>,
        targets: usize,
        node: usize,
        path: &Path,
    ) -> Result<Value, LoadError> {
        let frames = take.frame_count();
        if frames == 0 {
            return Err(err(path, "the take has no frames"));
        }
        let times: Vec<f32> = (0..frames).map(|f| f as f32 / take.frame_rate()).collect();
        let time_view = self.view(&Self::floats(times.iter().copied()), None);
        self.accessors.push(json!({
            "bufferView": time_view, "componentType": 5126, "count": frames, "type": "SCALAR",
            "min": [times[0]], "max": [times[frames - 1]]
        }));
        let input = self.accessors.len() - 1;
        let weight_view = self.view(&Self::floats(weights), None);
        self.accessors.push(json!({
            "bufferView": weight_view, "componentType": 5126, "count": frames * targets, "type": "SCALAR"
        }));
        let output = self.accessors.len() - 1;
        Ok(json!({
            "name": name,
            "samplers": [{ "input": input, "output": output, "interpolation": "LINEAR" }],
            "channels": [{ "sampler": 0, "target": { "node": node, "path": "weights" } }]
        }))
    }
}

/// Appends a linear sampler of `output` over `input` to `animation`; returns its index.
fn add_sampler(animation: &mut Value, input: &Value, output: usize) -> usize {
    let samplers = animation["samplers"].as_array_mut().expect("the animation has samplers");
    samplers.push(json!({ "input": input, "output": output, "interpolation": "LINEAR" }));
    samplers.len() - 1
}

/// The head and eye nodes a character names without a profile, as [`crate::RotationNodes`]: a
/// VRM avatar's humanoid bones (VRM 1.0 `humanBones.head` …, VRM 0.x `humanBones[]`), else a
/// skinned character's joints by the names rigging tools give them ([`skeleton_joints`]); each
/// only where the take has its angles and the node a name no other node has (the nodes are
/// looked up by name).
fn found_rotation_nodes(doc: &Document, vrm: bool, take: &Animation) -> crate::RotationNodes {
    let names: Vec<Option<&str>> = doc.gltf.nodes().map(|n| n.name()).collect();
    let nodes = if vrm {
        let bones = crate::vrm::HeadBones::of_json(&doc.json);
        [bones.head, bones.left_eye, bones.right_eye]
    } else {
        skeleton_joints(doc, &names)
    };
    let [head, left_eye, right_eye] = std::array::from_fn(|role| {
        let name = (*names.get(nodes[role]?)?)?;
        let unique = names.iter().filter(|n| **n == Some(name)).count() == 1;
        let has_angles = crate::RotationNodes::CHANNELS[role].iter().all(|c| take.channel_index(c).is_some());
        (unique && has_angles).then(|| name.to_string())
    });
    crate::RotationNodes { head, left_eye, right_eye }
}

/// The head, left-eye and right-eye joints of the file's skins, by their names as rigging tools
/// write them (`Head`, `mixamorig:Head`, `Bip01 Head`; `LeftEye`, `eye.L`, `Eye_L`, `L_Eye`, and
/// the right ones): a role only where exactly one joint has such a name.
fn skeleton_joints(doc: &Document, names: &[Option<&str>]) -> [Option<usize>; 3] {
    let joints: std::collections::BTreeSet<usize> =
        doc.gltf.skins().flat_map(|s| s.joints().map(|j| j.index()).collect::<Vec<_>>()).collect();
    // Lower case, letters and digits only: `mixamorig:LeftEye` → `mixamoriglefteye`.
    let key = |name: &str| -> String {
        name.chars().filter(|c| c.is_ascii_alphanumeric()).collect::<String>().to_ascii_lowercase()
    };
    let role = |endings: &[&str], not: &[&str]| -> Option<usize> {
        let matching: Vec<usize> = joints
            .iter()
            .copied()
            .filter(|&j| {
                names.get(j).copied().flatten().is_some_and(|n| {
                    let k = key(n);
                    endings.iter().any(|e| k.ends_with(e)) && !not.iter().any(|e| k.ends_with(e))
                })
            })
            .collect();
        match matching[..] {
            [joint] => Some(joint),
            _ => None,
        }
    };
    [
        role(&["head"], &["forehead"]),
        role(&["lefteye", "eyeleft", "eyel", "leye"], &[]),
        role(&["righteye", "eyeright", "eyer", "reye"], &[]),
    ]
}

/// How a take's channels become a mesh's morph weights: by the targets' names, or, for a VRM
/// avatar (whose takes are on its expressions), through its expressions' binds.
enum Drive<'a> {
    ByName,
    Vrm(&'a crate::vrm::Expressions),
}

impl Drive<'_> {
    /// The weights of glTF mesh `mesh` (its `targets`, named) over the take, frame-major; `None`
    /// when the take moves none of them.
    fn weights(&self, take: &Animation, mesh: usize, targets: &[String]) -> Option<Vec<f32>> {
        match self {
            Drive::ByName => {
                let columns: Vec<Option<usize>> = targets.iter().map(|t| take.channel_index(t)).collect();
                if columns.iter().all(Option::is_none) {
                    return None;
                }
                Some(
                    (0..take.frame_count())
                        .flat_map(|f| columns.iter().map(move |c| c.map_or(0.0, |c| take.frame(f)[c])))
                        .collect(),
                )
            }
            Drive::Vrm(vrm) => {
                if !vrm.list.iter().any(|e| e.binds.iter().any(|b| b.mesh == mesh)) {
                    return None;
                }
                let columns: Vec<Option<usize>> =
                    vrm.list.iter().map(|e| take.channel_index(&e.name)).collect();
                if columns.iter().all(Option::is_none) {
                    return None;
                }
                Some(
                    (0..take.frame_count())
                        .flat_map(|f| {
                            let expressions: Vec<f32> =
                                columns.iter().map(|c| c.map_or(0.0, |c| take.frame(f)[c])).collect();
                            vrm.morph_weights(&expressions, mesh, targets.len())
                        })
                        .collect(),
                )
            }
        }
    }
}

/// A Live Link head or eye rotation: `Ry(yaw) · Rx(pitch) · Rz(roll)`, angles in radians.
pub fn rotation_of(yaw: f32, pitch: f32, roll: f32) -> glam::Quat {
    glam::Quat::from_rotation_y(yaw) * glam::Quat::from_rotation_x(pitch) * glam::Quat::from_rotation_z(roll)
}

/// The GLB container of `json` and `bin`: the JSON chunk (space-padded), then the BIN chunk
/// (zero-padded) unless it is empty.
pub fn glb_bytes(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut text = serde_json::to_vec(json).expect("glTF JSON serialises");
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    let mut bin = bin.to_vec();
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + text.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    out
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), LoadError> {
    atomicfile::write(path, bytes).map_err(|source| LoadError::Io { at: Location::file(path), source })
}

/// Writes `rig` as a GLB (in metres, converted from the rig's units when known): one node, one
/// mesh with a morph target per shape (sparse accessors for
/// shapes stored sparse), target names in `extras.targetNames`, UVs when the rig has them (as
/// corners split per vertex where a vertex's corners differ), and, with `take`, its weights as a
/// morph-weight animation (channels matched to shapes by exact name; others, such as head
/// rotations, are not part of it).
pub fn write_glb(rig: &Rig, take: Option<&Animation>, path: &Path) -> Result<(), LoadError> {
    // glTF's unit is the metre; a rig of unknown units is written as it is.
    let scaled;
    let rig = match rig.units().meters() {
        Some(m) if m != 1.0 => {
            scaled = rig.clone().scaled(m).with_units(Units::Meters);
            &scaled
        }
        _ => rig,
    };
    // glTF attributes are per vertex; a rig's UVs are per corner. Split vertices whose corners
    // carry different UVs (none are split for a rig without UVs).
    let (mut source_vertex, mut corner_uv, mut triangles) = (Vec::new(), Vec::new(), Vec::new());
    let mut seen = std::collections::HashMap::new();
    for (t, tri) in rig.triangles().iter().enumerate() {
        let mut out = [0u32; 3];
        for c in 0..3 {
            let uv = rig.uvs().map(|u| u.coords[u.triangles[t][c] as usize]);
            let key = (tri[c], uv.map(|[a, b]| (a.to_bits(), b.to_bits())));
            out[c] = *seen.entry(key).or_insert_with(|| {
                source_vertex.push(tri[c] as usize);
                corner_uv.push(uv);
                (source_vertex.len() - 1) as u32
            });
        }
        triangles.push(out);
    }
    let n = source_vertex.len();
    let mut bin = Bin::default();
    let positions: Vec<[f32; 3]> = source_vertex.iter().map(|&v| rig.neutral()[v]).collect();
    let position = bin.vec3(&positions, Some(34962));
    let mut attributes = json!({ "POSITION": position });
    if rig.uvs().is_some() {
        let uv: Vec<f32> =
            corner_uv.iter().flat_map(|uv| uv.map_or([0.0, 0.0], |[u, v]| [u, 1.0 - v])).collect();
        let view = bin.view(&Bin::floats(uv), Some(34962));
        bin.accessors.push(json!({ "bufferView": view, "componentType": 5126, "count": n, "type": "VEC2" }));
        attributes["TEXCOORD_0"] = json!(bin.accessors.len() - 1);
    }
    let index_view =
        bin.view(&triangles.iter().flatten().flat_map(|i| i.to_le_bytes()).collect::<Vec<u8>>(), Some(34963));
    bin.accessors.push(json!({ "bufferView": index_view, "componentType": 5125, "count": triangles.len() * 3, "type": "SCALAR" }));
    let indices = bin.accessors.len() - 1;
    let split = source_vertex.iter().enumerate().any(|(i, &v)| i != v) || n != rig.vertex_count();
    let targets: Vec<Value> = rig
        .shapes()
        .iter()
        .map(|shape| {
            let accessor = if split {
                let dense = shape.delta.to_dense(rig.vertex_count());
                let per_vertex: Vec<[f32; 3]> = source_vertex.iter().map(|&v| dense[v]).collect();
                bin.delta(&Delta::auto(per_vertex), n)
            } else {
                bin.delta(&shape.delta, n)
            };
            json!({ "POSITION": accessor })
        })
        .collect();
    let names: Vec<String> = rig.shape_names().map(str::to_string).collect();
    let mut primitive = json!({ "attributes": attributes, "indices": indices, "mode": 4 });
    let mut mesh = json!({ "name": rig.name(), "primitives": [], "extras": { "targetNames": names } });
    if !targets.is_empty() {
        primitive["targets"] = json!(targets);
        mesh["weights"] = json!(vec![0.0; targets.len()]);
    }
    mesh["primitives"] = json!([primitive]);
    let mut document = json!({
        "asset": { "version": "2.0", "generator": concat!("faceretarget ", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "name": rig.name(), "mesh": 0 }],
        "meshes": [mesh],
    });
    if let Some(take) = take {
        let weights = Drive::ByName
            .weights(take, 0, &names)
            .ok_or_else(|| err(path, "the take drives none of the mesh's morph targets (names are exact)"))?;
        let animation = bin.animation(take, "retargeted", weights, names.len(), 0, path)?;
        document["animations"] = json!([animation]);
    }
    document["accessors"] = json!(bin.accessors);
    document["bufferViews"] = json!(bin.views);
    document["buffers"] = json!([{ "byteLength": bin.bytes.len().div_ceil(4) * 4 }]);
    write(path, &glb_bytes(&document, &bin.bytes))
}

/// A `.gltf` file's JSON and the binary chunk of the self-contained GLB it becomes: every buffer
/// (already loaded and checked in `doc`) joined into one, each 4-byte aligned, its views moved
/// with it; every image stored in a URI (a file beside it or a data URI) moved into a view of
/// its own, with its MIME type.
fn self_contained(path: &Path, doc: &Document) -> Result<(Value, Vec<u8>), LoadError> {
    let mut json = doc.json.clone();
    let mut chunk = Vec::new();
    let mut starts = Vec::new();
    for data in &doc.buffers {
        starts.push(chunk.len());
        chunk.extend_from_slice(data);
        chunk.resize(chunk.len().next_multiple_of(4), 0);
    }
    for view in json["bufferViews"].as_array_mut().into_iter().flatten() {
        let buffer = view["buffer"].as_u64().unwrap_or(0) as usize;
        let offset = view["byteOffset"].as_u64().unwrap_or(0) as usize;
        view["buffer"] = json!(0);
        view["byteOffset"] = json!(starts.get(buffer).copied().unwrap_or(0) + offset);
    }
    let mut views = json["bufferViews"].as_array().map_or(0, Vec::len);
    let mut new_views = Vec::new();
    for (i, image) in json["images"].as_array_mut().into_iter().flatten().enumerate() {
        let Some(uri) = image["uri"].as_str().map(str::to_string) else { continue };
        let at = || format!("image {i}");
        let (data, mime) = if let Some(rest) = uri.strip_prefix("data:") {
            let (mime, data) = rest
                .split_once(";base64,")
                .ok_or_else(|| err(path, format!("{}: a data URI must be base64", at())))?;
            let data = base64::engine::general_purpose::STANDARD
                .decode(data)
                .map_err(|e| err(path, format!("{}: bad base64 data: {e}", at())))?;
            (data, mime.to_string())
        } else {
            let file = file_beside(path, &uri, &at())?;
            let data = crate::fsutil::read_file(&file)
                .map_err(|source| LoadError::Io { at: Location::file(&file), source })?;
            let extension = file.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
            let mime = match extension.as_deref() {
                Some("png") => "image/png",
                Some("jpg" | "jpeg") => "image/jpeg",
                Some("webp") => "image/webp",
                Some("ktx2") => "image/ktx2",
                _ => {
                    return Err(err(
                        path,
                        format!("{}: `{uri}` is not a PNG, JPEG, WebP or KTX2 image", at()),
                    ))
                }
            };
            (data, mime.to_string())
        };
        let offset = chunk.len();
        chunk.extend_from_slice(&data);
        chunk.resize(chunk.len().next_multiple_of(4), 0);
        new_views.push(json!({ "buffer": 0, "byteOffset": offset, "byteLength": data.len() }));
        let object = image.as_object_mut().expect("an image is an object");
        object.remove("uri");
        object.insert("bufferView".into(), json!(views));
        object.insert("mimeType".into(), json!(mime));
        views += 1;
    }
    if !new_views.is_empty() {
        if !json["bufferViews"].is_array() {
            json["bufferViews"] = json!([]);
        }
        json["bufferViews"].as_array_mut().expect("just made an array").extend(new_views);
    }
    json["buffers"] = if chunk.is_empty() { json!([]) } else { json!([{ "byteLength": chunk.len() }]) };
    Ok((json, chunk))
}

/// The VRM expressions of the glTF file at `path`, `None` if it is not a VRM avatar.
pub fn read_vrm_expressions(path: &Path) -> Result<Option<crate::vrm::Expressions>, LoadError> {
    vrm_expressions(path, &open(path)?)
}

/// Writes `take` — weights of a VRM avatar's expressions, one channel per expression (head and
/// eye angles are left out) — as a VRM Animation (`.vrma`, `VRMC_vrm_animation` 1.0): one node
/// per expression, preset or custom by its name, whose translation's x is the expression's weight
/// over the take's frame times, as VRM runtimes (three-vrm's `VRMAnimationLoaderPlugin`) read it.
pub fn write_vrma(take: &Animation, path: &Path) -> Result<(), LoadError> {
    let expressions: Vec<(usize, &String)> = take
        .channels()
        .iter()
        .enumerate()
        .filter(|(_, c)| !crate::animation::LIVE_LINK_ROTATIONS.iter().any(|r| r.eq_ignore_ascii_case(c)))
        .collect();
    let frames = take.frame_count();
    if expressions.is_empty() || frames == 0 {
        return Err(err(path, "a VRM Animation needs a take with frames and expression channels"));
    }
    let mut bin = Bin::default();
    let times: Vec<f32> = (0..frames).map(|f| f as f32 / take.frame_rate()).collect();
    let time_view = bin.view(&Bin::floats(times.iter().copied()), None);
    bin.accessors.push(json!({
        "bufferView": time_view, "componentType": 5126, "count": frames, "type": "SCALAR",
        "min": [times[0]], "max": [times[frames - 1]]
    }));
    let (mut nodes, mut samplers, mut channels) = (Vec::new(), Vec::new(), Vec::new());
    let (mut preset, mut custom) = (serde_json::Map::new(), serde_json::Map::new());
    for (i, &(c, name)) in expressions.iter().enumerate() {
        let values = (0..frames).flat_map(|f| [take.frame(f)[c], 0.0, 0.0]);
        let view = bin.view(&Bin::floats(values), None);
        bin.accessors
            .push(json!({ "bufferView": view, "componentType": 5126, "count": frames, "type": "VEC3" }));
        samplers.push(json!({ "input": 0, "output": bin.accessors.len() - 1, "interpolation": "LINEAR" }));
        channels.push(json!({ "sampler": i, "target": { "node": i, "path": "translation" } }));
        nodes.push(json!({ "name": name }));
        let group = if crate::vrm::PRESETS.contains(&name.as_str()) { &mut preset } else { &mut custom };
        group.insert(name.clone(), json!({ "node": i }));
    }
    let document = json!({
        "asset": { "version": "2.0", "generator": "faceretarget" },
        "extensionsUsed": ["VRMC_vrm_animation"],
        "extensions": { "VRMC_vrm_animation": {
            "specVersion": "1.0",
            "expressions": { "preset": preset, "custom": custom },
        } },
        "scene": 0,
        "scenes": [{ "nodes": (0..nodes.len()).collect::<Vec<_>>() }],
        "nodes": nodes,
        "animations": [{ "name": "take", "samplers": samplers, "channels": channels }],
        "accessors": bin.accessors,
        "bufferViews": bin.views,
        "buffers": [{ "byteLength": bin.bytes.len().div_ceil(4) * 4 }],
    });
    write(path, &glb_bytes(&document, &bin.bytes))
}

/// Keys a morph-weight animation may have before it is resampled.
const MAX_ANIMATION_KEYS: usize = 1 << 20;

/// The take a glTF character plays: the morph-target weights that its first animation with a
/// weights channel gives the mesh [`load_gltf`] reads as the rig (`mesh_name_wanted`, or the
/// one it picks), one channel per target by name, sampled at the keys' own rate (the median
/// spacing) with the sampler's interpolation. Node rotations are not read. What `retarget
/// --out take.glb` writes reads back frame for frame.
pub fn read_morph_animation(path: &Path, mesh_name_wanted: Option<&str>) -> Result<Animation, LoadError> {
    let doc = open(path)?;
    if vrm_expressions(path, &doc)?.is_some() {
        return Err(err(
            path,
            "a VRM avatar's animation is of its morph targets, not of its expressions (the rig's shapes): \
             give the take as CSV or JSON",
        ));
    }
    let rig = load_gltf(path, mesh_name_wanted)?;
    let mesh = doc
        .gltf
        .meshes()
        .find(|m| mesh_name(m) == rig.name())
        .ok_or_else(|| err(path, format!("mesh `{}` vanished", rig.name())))?;
    let count = mesh.primitives().next().map_or(0, |p| p.morph_targets().len());
    let names = target_names(path, &mesh, count)?;
    let shows = |node: &gltf::Node| node.mesh().is_some_and(|m| m.index() == mesh.index());
    let found = doc.gltf.animations().find_map(|a| {
        a.channels()
            .find(|c| {
                c.target().property() == gltf::animation::Property::MorphTargetWeights
                    && shows(&c.target().node())
            })
            .map(|c| (a.name().unwrap_or("animation").to_string(), c))
    });
    let Some((animation, channel)) = found else {
        return Err(err(path, format!("no animation moves the morph targets of mesh `{}`", rig.name())));
    };
    let sampler = channel.sampler();
    let at = format!("animation `{animation}`");
    check_accessor(
        path,
        &doc,
        &sampler.input(),
        &format!("{at} key times"),
        &[(DataType::F32, Dimensions::Scalar)],
    )?;
    check_accessor(
        path,
        &doc,
        &sampler.output(),
        &format!("{at} weights"),
        &[
            (DataType::F32, Dimensions::Scalar),
            (DataType::U8, Dimensions::Scalar),
            (DataType::U16, Dimensions::Scalar),
            (DataType::I8, Dimensions::Scalar),
            (DataType::I16, Dimensions::Scalar),
        ],
    )?;
    let reader = channel.reader(|b| doc.buffers.get(b.index()).map(Vec::as_slice));
    let times: Vec<f32> =
        reader.read_inputs().ok_or_else(|| err(path, format!("{at}: no key times")))?.collect();
    let outputs: Vec<f32> = match reader.read_outputs() {
        Some(gltf::animation::util::ReadOutputs::MorphTargetWeights(w)) => w.into_f32().collect(),
        _ => return Err(err(path, format!("{at}: its weights cannot be read"))),
    };
    let keys = times.len();
    if keys > MAX_ANIMATION_KEYS {
        return Err(err(path, format!("{at}: {keys} keys (at most {MAX_ANIMATION_KEYS} are read)")));
    }
    if times.iter().any(|t| !t.is_finite()) || times.windows(2).any(|w| w[1] <= w[0]) {
        return Err(err(path, format!("{at}: key times are not finite and increasing")));
    }
    let cubic = sampler.interpolation() == gltf::animation::Interpolation::CubicSpline;
    let per_key = if cubic { 3 * count } else { count };
    if count == 0 || outputs.len() != keys * per_key {
        return Err(err(
            path,
            format!("{at}: {} weights for {keys} keys of {count} morph targets", outputs.len()),
        ));
    }
    if let Some(i) = outputs.iter().position(|v| !v.is_finite()) {
        return Err(err(path, format!("{at}: weight {i} is not finite")));
    }
    // A cubic spline's key holds in-tangents, values, out-tangents: its values are sampled
    // linearly between keys.
    let value = |key: usize, target: usize| outputs[key * per_key + if cubic { count } else { 0 } + target];
    let mut spacing: Vec<f32> = times.windows(2).map(|w| w[1] - w[0]).collect();
    spacing.sort_by(f32::total_cmp);
    let rate = spacing.get(spacing.len() / 2).map_or(30.0, |dt| 1.0 / dt);
    // Key times stored as f32 seconds put 60 fps at 60.00006: a whole rate within that is meant.
    let rate = if (rate - rate.round()).abs() <= 1e-4 * rate { rate.round() } else { rate };
    let duration = times[keys - 1] - times[0];
    let frames = (duration * rate).round() as usize + 1;
    if frames > MAX_ANIMATION_KEYS {
        return Err(err(path, format!("{at}: {frames} frames at {rate} fps (at most {MAX_ANIMATION_KEYS})")));
    }
    let step = sampler.interpolation() == gltf::animation::Interpolation::Step;
    let mut values = Vec::with_capacity(frames * count);
    let mut key = 0;
    for f in 0..frames {
        let t = times[0] + f as f32 / rate;
        while key + 1 < keys && times[key + 1] <= t {
            key += 1;
        }
        let next = (key + 1).min(keys - 1);
        let along = if next == key || step {
            0.0
        } else {
            ((t - times[key]) / (times[next] - times[key])).clamp(0.0, 1.0)
        };
        values.extend((0..count).map(|k| value(key, k) + along * (value(next, k) - value(key, k))));
    }
    Animation::new(names, rate, values).map_err(|e| err(path, format!("{at}: {e}")))
}

/// Writes to `out` the GLB `original` with `take` added as a morph-weight animation `name` of
/// mesh `mesh_name` (or the one [`load_gltf`] picks without a name), on every node that uses it;
/// everything else in the file is kept as it was, except an animation of the same name, which
/// the new one replaces (retargeting a take again into a character that has it). The character's
/// other meshes whose morph targets share names with the take's channels (a head's teeth, tongue,
/// eyes and lashes) are animated with it, by name. A GLB must hold its data in its binary chunk
/// (what Blender and most exporters write); a `.gltf` with its buffers and images in files
/// beside it (or data URIs) becomes a self-contained GLB: its buffers joined into the binary
/// chunk, its images stored in it.
///
/// With `rotation_nodes`, the take's head and eye angles (radians; Live Link's `HeadYaw` …
/// `RightEyeRoll`) turn the named nodes: each frame's rotation is the node's rest rotation times
/// [`rotation_of`]`(yaw, pitch, roll)`.
pub fn add_animation_to_glb(
    original: &Path,
    mesh_name_wanted: Option<&str>,
    take: &Animation,
    name: &str,
    rotation_nodes: &crate::RotationNodes,
    out: &Path,
) -> Result<(), LoadError> {
    let doc = open(original)?;
    let bytes = crate::fsutil::read_file(original)
        .map_err(|source| LoadError::Io { at: Location::file(original), source })?;
    let (mut json, chunk): (Value, Vec<u8>) = if bytes.starts_with(b"glTF") {
        let glb = gltf::binary::Glb::from_slice(&bytes)
            .map_err(|e| err(original, format!("a take is added to a .glb file ({e})")))?;
        let has_bin_buffer =
            doc.gltf.buffers().next().is_some_and(|b| matches!(b.source(), gltf::buffer::Source::Bin));
        if doc.gltf.buffers().len() > 1 || (doc.gltf.buffers().len() == 1 && !has_bin_buffer) {
            return Err(err(
                original,
                "its data is not all in the GLB's binary chunk: re-export it as a self-contained .glb",
            ));
        }
        let json = serde_json::from_slice(&glb.json).map_err(|e| err(original, e.to_string()))?;
        (json, glb.bin.map(|b| b.to_vec()).unwrap_or_default())
    } else {
        self_contained(original, &doc)?
    };
    let rig_mesh = load_gltf(original, mesh_name_wanted)?;
    let mesh = doc
        .gltf
        .meshes()
        .find(|m| mesh_name(m) == rig_mesh.name())
        .ok_or_else(|| err(original, format!("mesh `{}` vanished", rig_mesh.name())))?;
    let targets =
        target_names(original, &mesh, mesh.primitives().next().map_or(0, |p| p.morph_targets().len()))?;
    let nodes_showing = |mesh: usize| -> Vec<usize> {
        doc.gltf.nodes().filter(|n| n.mesh().is_some_and(|m| m.index() == mesh)).map(|n| n.index()).collect()
    };
    let nodes = nodes_showing(mesh.index());
    if nodes.is_empty() {
        return Err(err(original, format!("no node shows mesh `{}`", rig_mesh.name())));
    }
    let mut bin = Bin { bytes: chunk, ..Bin::default() };
    let first_view = json["bufferViews"].as_array().map_or(0, Vec::len);
    let first_accessor = json["accessors"].as_array().map_or(0, Vec::len);
    let vrm = vrm_expressions(original, &doc)?;
    let drive = vrm.as_ref().map_or(Drive::ByName, Drive::Vrm);
    let weights = drive.weights(take, mesh.index(), &targets).ok_or_else(|| {
        err(
            original,
            match vrm {
                Some(_) => "the take drives none of the avatar's expressions (names are exact)",
                None => "the take drives none of the mesh's morph targets (names are exact)",
            },
        )
    })?;
    let mut animation = bin.animation(take, name, weights, targets.len(), nodes[0], original)?;
    let sampler = animation["channels"][0]["sampler"].clone();
    let mut channels: Vec<Value> = nodes
        .iter()
        .map(|&node| json!({ "sampler": sampler, "target": { "node": node, "path": "weights" } }))
        .collect();
    let input = animation["samplers"][0]["input"].clone();
    // A VRM avatar's humanoid or a skinned character's skeleton names its head and eye bones:
    // the take's angles turn them unless a profile names other nodes.
    let found;
    let rotation_nodes = if rotation_nodes.named().is_empty() {
        found = found_rotation_nodes(&doc, vrm.is_some(), take);
        &found
    } else {
        rotation_nodes
    };
    // The character's other meshes that share shape names with the take (teeth, tongue, eyes,
    // lashes) follow it: each a weights channel with its own targets' values by name, 0 where
    // the take has none.
    for other in doc.gltf.meshes().filter(|m| m.index() != mesh.index()) {
        let count = other.primitives().next().map_or(0, |p| p.morph_targets().len());
        let shown = nodes_showing(other.index());
        if count == 0 || shown.is_empty() {
            continue;
        }
        let Some(values) = drive.weights(take, other.index(), &target_names(original, &other, count)?) else {
            continue;
        };
        let view = bin.view(&Bin::floats(values), None);
        bin.accessors.push(json!({
            "bufferView": view, "componentType": 5126, "count": take.frame_count() * count, "type": "SCALAR"
        }));
        let sampler = add_sampler(&mut animation, &input, bin.accessors.len() - 1);
        channels.extend(
            shown
                .iter()
                .map(|&node| json!({ "sampler": sampler, "target": { "node": node, "path": "weights" } })),
        );
    }
    for (name, angles) in rotation_nodes.named() {
        let node = doc.gltf.nodes().find(|n| n.name() == Some(name)).ok_or_else(|| {
            let names: Vec<&str> = doc.gltf.nodes().filter_map(|n| n.name()).collect();
            err(
                original,
                format!(
                    "the profile names node `{name}`, which the file lacks (nodes: {})",
                    names.join(", ")
                ),
            )
        })?;
        if matches!(node.transform(), gltf::scene::Transform::Matrix { .. }) {
            return Err(err(
                original,
                format!("node `{name}` has a matrix; animated nodes need translation/rotation/scale"),
            ));
        }
        let columns: Vec<usize> = angles
            .iter()
            .map(|c| {
                take.channel_index(c)
                    .ok_or_else(|| err(original, format!("the take has no `{c}` channel for node `{name}`")))
            })
            .collect::<Result<_, _>>()?;
        let (_, rest, _) = node.transform().decomposed();
        let rest = glam::Quat::from_array(rest);
        let quaternions = (0..take.frame_count()).flat_map(|f| {
            let a = |i: usize| take.frame(f)[columns[i]];
            (rest * rotation_of(a(0), a(1), a(2))).to_array()
        });
        let view = bin.view(&Bin::floats(quaternions), None);
        bin.accessors.push(
            json!({ "bufferView": view, "componentType": 5126, "count": take.frame_count(), "type": "VEC4" }),
        );
        let sampler = add_sampler(&mut animation, &input, bin.accessors.len() - 1);
        channels.push(json!({ "sampler": sampler, "target": { "node": node.index(), "path": "rotation" } }));
    }
    animation["channels"] = json!(channels);
    // Renumber the new views and accessors after the file's own.
    for view in &mut bin.views {
        view["buffer"] = json!(0);
    }
    for accessor in &mut bin.accessors {
        let v = accessor["bufferView"].as_u64().unwrap_or(0) as usize;
        accessor["bufferView"] = json!(first_view + v);
    }
    for s in animation["samplers"].as_array_mut().into_iter().flatten() {
        for key in ["input", "output"] {
            let a = s[key].as_u64().unwrap_or(0) as usize;
            s[key] = json!(first_accessor + a);
        }
    }
    let push = |json: &mut Value, key: &str, items: Vec<Value>| {
        if !json[key].is_array() {
            json[key] = json!([]);
        }
        json[key].as_array_mut().expect("just made an array").extend(items);
    };
    push(&mut json, "bufferViews", bin.views);
    push(&mut json, "accessors", bin.accessors);
    // The animation it replaces leaves its accessors behind, unused (valid glTF).
    if let Some(animations) = json["animations"].as_array_mut() {
        animations.retain(|a| a["name"].as_str() != Some(name));
    }
    push(&mut json, "animations", vec![animation]);
    if !json["buffers"].is_array() || json["buffers"].as_array().is_some_and(Vec::is_empty) {
        json["buffers"] = json!([{}]);
    }
    json["buffers"][0]["byteLength"] = json!(bin.bytes.len().div_ceil(4) * 4);
    write(out, &glb_bytes(&json, &bin.bytes))
}
