//! A Wavefront OBJ reader that keeps the file's vertex order.
//!
//! Blendshape data refers to vertices by their position in the file: ICT-FaceKit's region table
//! ("face = vertices [0:9408]") and MakeHuman's `.target` files (`index dx dy dz`) both index the
//! `v` lines as written. `tobj` re-indexes each model's vertices by first use and drops unused
//! ones, which breaks both index spaces, and its errors carry no line number; so rigs are read
//! here. The tests cross-check this reader against `tobj` on the same files.

use crate::error::{LoadError, Location};
use std::path::Path;

/// Marks a face corner without a texture coordinate.
pub const NO_UV: u32 = u32::MAX;

/// Polygons of an OBJ file with their groups and materials, vertices in file order.
#[derive(Debug, Clone, Default)]
pub struct ObjMesh {
    /// `v` lines, in file order.
    pub positions: Vec<[f32; 3]>,
    /// `vt` lines, in file order (v as written, not flipped).
    pub texcoords: Vec<[f32; 2]>,
    /// Start of each face in `corner_vertices` / `corner_uvs`; one more entry than faces.
    pub face_start: Vec<u32>,
    /// 0-based vertex index of each face corner.
    pub corner_vertices: Vec<u32>,
    /// 0-based texcoord index of each face corner, or [`NO_UV`].
    pub corner_uvs: Vec<u32>,
    /// Index into `groups` of each face (the last `g`/`o` before it).
    pub face_group: Vec<u32>,
    /// Index into `materials` of each face (the last `usemtl` before it).
    pub face_material: Vec<u32>,
    /// 1-based line of each face, for error messages.
    pub face_line: Vec<u32>,
    /// Group names; index 0 is `""` (faces before any `g`).
    pub groups: Vec<String>,
    /// Material names; index 0 is `""` (faces before any `usemtl`).
    pub materials: Vec<String>,
}

impl ObjMesh {
    /// Number of polygons.
    pub fn face_count(&self) -> usize {
        self.face_start.len().saturating_sub(1)
    }

    /// Corner vertex indices of face `f`.
    pub fn face(&self, f: usize) -> &[u32] {
        &self.corner_vertices[self.face_start[f] as usize..self.face_start[f + 1] as usize]
    }

    /// Corner texcoord indices of face `f`.
    pub fn face_uvs(&self, f: usize) -> &[u32] {
        &self.corner_uvs[self.face_start[f] as usize..self.face_start[f + 1] as usize]
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, LoadError> {
    crate::fsutil::read_file(path).map_err(|source| LoadError::Io { at: Location::file(path), source })
}

fn parse_err(path: &Path, line: usize, message: impl Into<String>) -> LoadError {
    LoadError::Parse { at: Location::line(path, line), message: message.into() }
}

fn parse_floats<const N: usize>(
    path: &Path,
    line: usize,
    mut fields: std::str::SplitAsciiWhitespace<'_>,
    what: &'static str,
) -> Result<[f32; N], LoadError> {
    let mut out = [0.0f32; N];
    for slot in out.iter_mut() {
        let text = fields.next().ok_or_else(|| parse_err(path, line, format!("{what} needs {N} numbers")))?;
        let value: f32 =
            text.parse().map_err(|_| parse_err(path, line, format!("cannot parse `{text}` in {what}")))?;
        if !value.is_finite() {
            return Err(LoadError::NonFinite { at: Location::line(path, line), what, value });
        }
        *slot = value;
    }
    Ok(out)
}

/// A `v` line's position: `x y z`, optionally followed by `w` or by an `r g b` vertex colour
/// (both common); any other count of numbers is an error rather than silently read.
fn parse_vertex(
    path: &Path,
    line: usize,
    fields: std::str::SplitAsciiWhitespace<'_>,
) -> Result<[f32; 3], LoadError> {
    let rest: Vec<&str> = fields.clone().skip(3).collect();
    let position = parse_floats::<3>(path, line, fields, "vertex")?;
    if !matches!(rest.len(), 0 | 1 | 3) {
        return Err(parse_err(
            path,
            line,
            format!("vertex has {} numbers: expected x y z, x y z w, or x y z r g b", 3 + rest.len()),
        ));
    }
    if let Some(bad) = rest.iter().find(|t| t.parse::<f32>().is_err()) {
        return Err(parse_err(path, line, format!("cannot parse `{bad}` in vertex")));
    }
    Ok(position)
}

/// Resolves a 1-based (or negative, relative) OBJ index against `count` items seen so far.
fn resolve_index(path: &Path, line: usize, text: &str, count: usize) -> Result<u32, LoadError> {
    let raw: i64 =
        text.parse().map_err(|_| parse_err(path, line, format!("cannot parse face index `{text}`")))?;
    let index = if raw > 0 { raw - 1 } else { count as i64 + raw };
    if raw == 0 || index < 0 || index >= count as i64 {
        return Err(LoadError::IndexOutOfRange { at: Location::line(path, line), index: raw, count });
    }
    Ok(index as u32)
}

fn lines(bytes: &[u8]) -> impl Iterator<Item = (usize, &[u8])> {
    bytes.split(|&b| b == b'\n').enumerate().map(|(i, l)| (i + 1, l))
}

fn as_str<'a>(path: &Path, line: usize, bytes: &'a [u8]) -> Result<&'a str, LoadError> {
    std::str::from_utf8(bytes).map_err(|_| parse_err(path, line, "line is not UTF-8"))
}

/// Reads positions, texcoords and polygons (with groups and materials) of an OBJ file.
/// Normals, lines, points and smoothing groups are ignored: normals are recomputed from the
/// deformed mesh at render time.
pub fn read_obj(path: &Path) -> Result<ObjMesh, LoadError> {
    let bytes = read_bytes(path)?;
    let mut mesh = ObjMesh {
        face_start: vec![0],
        groups: vec![String::new()],
        materials: vec![String::new()],
        ..Default::default()
    };
    let (mut group, mut material) = (0u32, 0u32);
    for (line_no, raw) in lines(&bytes) {
        let text = as_str(path, line_no, raw)?;
        let mut fields = text.split_ascii_whitespace();
        match fields.next() {
            Some("v") => mesh.positions.push(parse_vertex(path, line_no, fields)?),
            Some("vt") => {
                let [u, v] = parse_floats(path, line_no, fields, "texture coordinate")?;
                mesh.texcoords.push([u, v]);
            }
            Some("f") => {
                let start = mesh.corner_vertices.len();
                for corner in fields {
                    let mut parts = corner.split('/');
                    let v = parts.next().unwrap_or("");
                    mesh.corner_vertices.push(resolve_index(path, line_no, v, mesh.positions.len())?);
                    let uv = match parts.next() {
                        Some(t) if !t.is_empty() => resolve_index(path, line_no, t, mesh.texcoords.len())?,
                        _ => NO_UV,
                    };
                    mesh.corner_uvs.push(uv);
                }
                if mesh.corner_vertices.len() - start < 3 {
                    return Err(parse_err(path, line_no, "a face needs at least 3 corners"));
                }
                mesh.face_start.push(mesh.corner_vertices.len() as u32);
                mesh.face_group.push(group);
                mesh.face_material.push(material);
                mesh.face_line.push(line_no as u32);
            }
            Some("g") | Some("o") => {
                let name = fields.collect::<Vec<_>>().join(" ");
                group = intern(&mut mesh.groups, name);
            }
            Some("usemtl") => {
                let name = fields.collect::<Vec<_>>().join(" ");
                material = intern(&mut mesh.materials, name);
            }
            _ => {}
        }
    }
    Ok(mesh)
}

fn intern(names: &mut Vec<String>, name: String) -> u32 {
    match names.iter().position(|n| *n == name) {
        Some(i) => i as u32,
        None => {
            names.push(name);
            (names.len() - 1) as u32
        }
    }
}

/// Reads only the `v` lines of an OBJ file that must share `neutral`'s topology, and checks
/// that its faces list the same vertex indices as the neutral's (the ICT-FaceKit layout: one
/// full OBJ per expression).
pub fn read_positions_matching(
    path: &Path,
    neutral: &ObjMesh,
    neutral_path: &Path,
) -> Result<Vec<[f32; 3]>, LoadError> {
    let bytes = read_bytes(path)?;
    let mut positions = Vec::with_capacity(neutral.positions.len());
    let mut face = 0usize;
    let mismatch = |face| LoadError::TopologyMismatch {
        at: Location::file(path),
        neutral: neutral_path.to_path_buf(),
        face,
    };
    for (line_no, raw) in lines(&bytes) {
        // As `read_obj` does: leading blanks do not change what a line is.
        let raw = &raw[raw.iter().position(|b| !b.is_ascii_whitespace()).unwrap_or(raw.len())..];
        match raw.first() {
            Some(b'v') if raw.get(1) == Some(&b' ') || raw.get(1) == Some(&b'\t') => {
                let text = as_str(path, line_no, raw)?;
                let mut fields = text.split_ascii_whitespace();
                fields.next();
                positions.push(parse_vertex(path, line_no, fields)?);
            }
            Some(b'f') if raw.get(1) == Some(&b' ') || raw.get(1) == Some(&b'\t') => {
                if face >= neutral.face_count() {
                    return Err(mismatch(face));
                }
                let text = as_str(path, line_no, raw)?;
                let expected = neutral.face(face);
                let mut n = 0;
                for corner in text.split_ascii_whitespace().skip(1) {
                    let v = corner.split('/').next().unwrap_or("");
                    let index = resolve_index(path, line_no, v, positions.len())?;
                    if expected.get(n) != Some(&index) {
                        return Err(mismatch(face));
                    }
                    n += 1;
                }
                if n != expected.len() {
                    return Err(mismatch(face));
                }
                face += 1;
            }
            _ => {}
        }
    }
    if positions.len() != neutral.positions.len() {
        return Err(LoadError::VertexCountMismatch {
            at: Location::file(path),
            neutral: neutral_path.to_path_buf(),
            found: positions.len(),
            expected: neutral.positions.len(),
        });
    }
    if face != neutral.face_count() {
        return Err(mismatch(face));
    }
    Ok(positions)
}

/// Fan-triangulates polygon `corners` (quads and convex n-gons as modelling tools export them).
pub fn fan<T: Copy>(corners: &[T], mut emit: impl FnMut([T; 3])) {
    for i in 1..corners.len().saturating_sub(1) {
        emit([corners[0], corners[i], corners[i + 1]]);
    }
}

/// OBJ text of a triangle mesh (1-based indices; `vt` per-corner when `uvs` is given).
pub fn obj_text(positions: &[[f32; 3]], triangles: &[[u32; 3]], uvs: Option<&crate::Uvs>) -> String {
    use std::fmt::Write;
    let mut out = String::with_capacity(positions.len() * 32 + triangles.len() * 24);
    for p in positions {
        let _ = writeln!(out, "v {} {} {}", p[0], p[1], p[2]);
    }
    match uvs {
        Some(uvs) => {
            for t in &uvs.coords {
                let _ = writeln!(out, "vt {} {}", t[0], t[1]);
            }
            for (t, u) in triangles.iter().zip(&uvs.triangles) {
                let _ = writeln!(
                    out,
                    "f {}/{} {}/{} {}/{}",
                    t[0] + 1,
                    u[0] + 1,
                    t[1] + 1,
                    u[1] + 1,
                    t[2] + 1,
                    u[2] + 1
                );
            }
        }
        None => {
            for t in triangles {
                let _ = writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
            }
        }
    }
    out
}

/// Writes [`obj_text`] atomically.
pub fn write_obj(
    path: &Path,
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    uvs: Option<&crate::Uvs>,
) -> Result<(), LoadError> {
    atomicfile::write(path, obj_text(positions, triangles, uvs).as_bytes())
        .map_err(|source| LoadError::Io { at: Location::file(path), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("blendshape-obj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn reads_groups_materials_and_relative_indices() {
        let path = write(
            "a.obj",
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\ng body\nusemtl skin\nf 1/1 2/1 3/1 4/1\ng helper\nf -1 -2 -3\n",
        );
        let mesh = read_obj(&path).unwrap();
        assert_eq!(mesh.face_count(), 2);
        assert_eq!(mesh.face(0), &[0, 1, 2, 3]);
        assert_eq!(mesh.face(1), &[3, 2, 1]);
        assert_eq!(mesh.face_uvs(1), &[NO_UV; 3]);
        assert_eq!(mesh.groups[mesh.face_group[0] as usize], "body");
        assert_eq!(mesh.groups[mesh.face_group[1] as usize], "helper");
        assert_eq!(mesh.materials[mesh.face_material[1] as usize], "skin");
        assert_eq!(mesh.face_line, vec![8, 10]);
    }

    #[test]
    fn errors_name_file_and_line() {
        let path = write("bad.obj", "v 0 0 0\nv 1 0 0\nv 1 nan 0\n");
        let err = read_obj(&path).unwrap_err().to_string();
        assert!(err.contains("bad.obj:3") && err.contains("non-finite"), "{err}");
        let path = write("bad2.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 7\n");
        let err = read_obj(&path).unwrap_err().to_string();
        assert!(err.contains("bad2.obj:4") && err.contains("out of range"), "{err}");
        let path = write("bad3.obj", "v 0 0\n");
        assert!(read_obj(&path).unwrap_err().to_string().contains("bad3.obj:1"));
        let missing = read_obj(Path::new("/nonexistent/x.obj")).unwrap_err().to_string();
        assert!(missing.contains("/nonexistent/x.obj"), "{missing}");
        // w and a vertex colour are fine; other counts are not silently read.
        let path = write("extra.obj", "v 0 0 0 1\nv 1 0 0 0.5 0.5 0.5\nv 1 1 0\nf 1 2 3\n");
        assert_eq!(read_obj(&path).unwrap().positions.len(), 3);
        let path = write("extra2.obj", "v 0 0 0\nv 1 0 0 7 8\n");
        let err = read_obj(&path).unwrap_err().to_string();
        assert!(err.contains("extra2.obj:2") && err.contains("5 numbers"), "{err}");
    }

    #[test]
    fn both_readers_read_lines_with_leading_blanks_alike() {
        let neutral_path = write("lead-n.obj", "  v 0 0 0\n\tv 1 0 0\nv 1 1 0\n f 1 2 3\n");
        let neutral = read_obj(&neutral_path).unwrap();
        assert_eq!((neutral.positions.len(), neutral.face_count()), (3, 1));
        let shape = write("lead-s.obj", " v 0 0 1\n  v 1 0 1\nv 1 1 1\n  f 1 2 3\n");
        let p = read_positions_matching(&shape, &neutral, &neutral_path).unwrap();
        assert_eq!(p, vec![[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0]]);
        let bad = write("lead-b.obj", "v 0 0 1\nv 1 0 1\nv 1 1 1 9 9\nf 1 2 3\n");
        assert!(read_positions_matching(&bad, &neutral, &neutral_path).is_err());
    }

    #[test]
    fn shape_topology_must_match() {
        let neutral_path = write("n.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n");
        let neutral = read_obj(&neutral_path).unwrap();
        let ok = write("s.obj", "v 0 0 1\nv 1 0 1\nv 1 1 1\nf 1 2 3\n");
        let p = read_positions_matching(&ok, &neutral, &neutral_path).unwrap();
        assert_eq!(p[2], [1.0, 1.0, 1.0]);
        let other = write("t.obj", "v 0 0 1\nv 1 0 1\nv 1 1 1\nf 1 3 2\n");
        assert!(matches!(
            read_positions_matching(&other, &neutral, &neutral_path),
            Err(LoadError::TopologyMismatch { face: 0, .. })
        ));
        let fewer = write("u.obj", "v 0 0 1\nv 1 0 1\nv 1 1 1\nv 2 2 2\nf 1 2 3\n");
        assert!(matches!(
            read_positions_matching(&fewer, &neutral, &neutral_path),
            Err(LoadError::VertexCountMismatch { found: 4, expected: 3, .. })
        ));
    }

    #[test]
    fn fan_triangulates_ngons() {
        let mut tris = vec![];
        fan(&[0, 1, 2, 3, 4], |t| tris.push(t));
        assert_eq!(tris, vec![[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
    }
}
