//! Tests on the real rigs and capture in `../shared/data`. They skip with a printed reason when
//! the folder is missing (a user's fresh clone) and fail when `CI=true` and it is missing.

use blendshape::{Animation, ChannelMap, Manifest, Rig, WeightPolicy};
use std::path::{Path, PathBuf};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn data_dir() -> Option<PathBuf> {
    let dir = repo_root().join("../shared/data");
    if dir.is_dir() {
        return Some(dir);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true but {} is missing", dir.display());
    }
    eprintln!("skipping: {} not found (the shared face data is not beside this checkout)", dir.display());
    None
}

fn load(manifest: &str) -> Rig {
    Manifest::load(&repo_root().join("rigs").join(manifest)).unwrap_or_else(|e| panic!("{manifest}: {e}"))
}

#[test]
fn ict_face_region() {
    if data_dir().is_none() {
        return;
    }
    let rig = load("ict-face.toml");
    assert_eq!(rig.vertex_count(), 9409);
    assert!(rig.shape_count() >= 53, "{} shapes", rig.shape_count());
    assert!(rig.shape_index("eyeBlink_L").is_some() && rig.shape_index("jawOpen").is_some());
    assert!(
        rig.shape_index("eyeLookUp_L").is_none()
            || rig.shapes()[rig.shape_index("eyeLookUp_L").unwrap()].delta.moved_vertices() > 0
    );
    // 9230 polygons, mostly quads: between one and two triangles each.
    let t = rig.triangles().len();
    assert!((9230..=2 * 9230).contains(&t), "{t} triangles");
    assert!(rig.uvs().is_some());
    assert_eq!(rig.source_vertices().unwrap().iter().max(), Some(&9408));
    let (lo, hi) = rig.bounds();
    let width = hi[0] - lo[0];
    assert!((12.0..25.0).contains(&width), "face is {width} cm wide");
    eprintln!(
        "ict-face: {} vertices, {} triangles, {} shapes ({} dense)",
        rig.vertex_count(),
        t,
        rig.shape_count(),
        rig.dense_shape_count()
    );
}

#[test]
fn ict_face_with_mouth_interior_keeps_the_face_and_adds_the_teeth() {
    if data_dir().is_none() {
        return;
    }
    let (face, mouth) = (load("ict-face.toml"), load("ict-face-mouth.toml"));
    // Face 9,409 + mouth socket 2,046 + eye sockets 2 × 384 + gums and tongue 2,977 + teeth
    // 4,412 + eyeballs 2 × 1,570 (ICT-FaceKit's region table).
    assert_eq!(mouth.vertex_count(), 22752);
    let sources = mouth.source_vertices().unwrap();
    assert!(sources[..9409].iter().copied().eq(0..9409u32), "the face block comes first, in order");
    assert!(sources[9409..].iter().all(|&v| (11248..=24590).contains(&v)));
    assert!(face.shape_names().eq(mouth.shape_names()), "the same shapes in the same order");
    // On the face block the two rigs agree for any weights: the interior adds, it changes nothing.
    let w: Vec<f32> = (0..face.shape_count()).map(|k| ((k * 7) % 10) as f32 / 10.0).collect();
    let (a, b) = (face.evaluate(&w).unwrap(), mouth.evaluate(&w).unwrap());
    assert!(a.iter().zip(&b[..9409]).all(|(p, q)| p == q));
    assert_eq!(face.triangles(), &mouth.triangles()[..face.triangles().len()]);
    // jawOpen carries the lower teeth down (ICT moves them with `jaw*`, outside the face block).
    let jaw = mouth.shape_index("jawOpen").unwrap();
    let mut open = vec![0.0; mouth.shape_count()];
    open[jaw] = 1.0;
    let posed = mouth.evaluate(&open).unwrap();
    let teeth_moved = (9409..mouth.vertex_count())
        .filter(|&v| (17039..=21450).contains(&sources[v]))
        .filter(|&v| mouth.neutral()[v][1] - posed[v][1] > 0.5)
        .count();
    assert!(teeth_moved > 1000, "jawOpen lowers only {teeth_moved} teeth vertices by > 5 mm");
}

#[test]
fn makehuman_head_units() {
    if data_dir().is_none() {
        return;
    }
    let arkit = load("makehuman-arkit.toml");
    assert_eq!(arkit.shape_count(), 52);
    assert!(arkit.shape_index("tongueOut").is_some());
    let expressions = load("makehuman-expressions.toml");
    assert_eq!(expressions.shape_count(), 34);
    assert!(expressions.shape_index("mouth-open").is_some());
    for rig in [&arkit, &expressions] {
        assert_eq!(rig.vertex_count(), arkit.vertex_count());
        assert!(rig.vertex_count() > 1000 && rig.vertex_count() < 13380, "{}", rig.vertex_count());
        assert!(rig.neutral().iter().all(|p| p[1] >= 6.2));
        eprintln!(
            "{}: {} vertices, {} triangles, {} shapes ({} dense)",
            rig.name(),
            rig.vertex_count(),
            rig.triangles().len(),
            rig.shape_count(),
            rig.dense_shape_count()
        );
    }
}

#[test]
fn live_link_capture_maps_onto_both_rigs() {
    let Some(data) = data_dir() else { return };
    let take = Animation::read_csv(&data.join("livelink/dao.csv"), 60.0).unwrap();
    assert_eq!(take.frame_count(), 180);
    assert_eq!(take.channels().len(), 61);
    let angles = [
        "HeadYaw",
        "HeadPitch",
        "HeadRoll",
        "LeftEyeYaw",
        "LeftEyePitch",
        "LeftEyeRoll",
        "RightEyeYaw",
        "RightEyePitch",
        "RightEyeRoll",
    ];

    let mh = load("makehuman-arkit.toml");
    let names: Vec<&str> = mh.shape_names().collect();
    let map = ChannelMap::by_name(take.channels(), &names);
    assert!(map.report.unmatched_target.is_empty(), "{}", map.report);
    assert_eq!(map.report.unmatched_source, angles);
    let on_mh = take.map_to_rig(&map, &mh, (0.0, 1.0), WeightPolicy::Clamp).unwrap();
    let jaw = take.channel_index("JawOpen").unwrap();
    assert_eq!(on_mh.frame(90)[mh.shape_index("jawOpen").unwrap()], take.frame(90)[jaw].clamp(0.0, 1.0));

    let ict = load("ict-face.toml");
    let names: Vec<&str> = ict.shape_names().collect();
    let map = ChannelMap::by_name(take.channels(), &names);
    // TongueOut has no ICT shape; BrowInnerUp and CheekPuff split into _L/_R.
    let mut expected: Vec<&str> = angles.to_vec();
    expected.insert(0, "TongueOut");
    let mut unmatched = map.report.unmatched_source.clone();
    unmatched.sort();
    expected.sort();
    assert_eq!(unmatched, expected, "{}", map.report);
    let split = map.report.matched.iter().filter(|m| m.2 == blendshape::MatchKind::Split).count();
    assert_eq!(split, 4, "{}", map.report);
    let on_ict = take.map_to_rig(&map, &ict, (0.0, 1.0), WeightPolicy::Clamp).unwrap();
    assert_eq!(on_ict.frame_count(), 180);
    for f in [0, 179] {
        let v = ict.evaluate(on_ict.frame(f)).unwrap();
        assert!(v.iter().flatten().all(|c| c.is_finite()));
    }
}

#[test]
fn obj_reader_agrees_with_tobj() {
    let Some(data) = data_dir() else { return };
    let path = data.join("ict-facekit/FaceXModel/generic_neutral_mesh.obj");
    let ours = blendshape::obj::read_obj(&path).unwrap();
    let options = tobj::LoadOptions { triangulate: true, single_index: false, ..Default::default() };
    let (models, _) = tobj::load_obj(&path, &options).unwrap();
    let mut ours_tris = Vec::new();
    for f in 0..ours.face_count() {
        blendshape::obj::fan(ours.face(f), |t| ours_tris.push(t.map(|v| ours.positions[v as usize])));
    }
    let mut theirs = Vec::new();
    for m in &models {
        let p = &m.mesh.positions;
        for t in m.mesh.indices.chunks(3) {
            theirs.push([0, 1, 2].map(|c| {
                let v = t[c] as usize * 3;
                [p[v], p[v + 1], p[v + 2]]
            }));
        }
    }
    assert_eq!(ours.positions.len(), 26719);
    assert_eq!(ours.face_count(), 26384);
    assert_eq!(ours_tris.len(), theirs.len());
    // Same triangles with the same corner positions, in the same order.
    assert!(ours_tris == theirs, "triangulations differ");
}

#[test]
fn ict_identity_moves_the_neutral_and_keeps_the_expressions() {
    if data_dir().is_none() {
        return;
    }
    let (base, other) = (load("ict-face.toml"), load("ict-face-identity.toml"));
    assert_eq!(base.triangles(), other.triangles());
    assert!(base.shape_names().eq(other.shape_names()));
    let moved = base
        .neutral()
        .iter()
        .zip(other.neutral())
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt())
        .sum::<f32>()
        / base.vertex_count() as f32;
    assert!(moved > 0.3, "the identity moved the neutral by only {moved} cm on average");
    // Same deltas: V(w) − neutral agrees for any weights.
    let w: Vec<f32> = (0..base.shape_count()).map(|k| ((k * 7) % 10) as f32 / 10.0).collect();
    let (a, b) = (base.evaluate(&w).unwrap(), other.evaluate(&w).unwrap());
    for v in 0..base.vertex_count() {
        for c in 0..3 {
            let (da, db) = (a[v][c] - base.neutral()[v][c], b[v][c] - other.neutral()[v][c]);
            assert!((da - db).abs() < 1e-4, "vertex {v}: {da} vs {db}");
        }
    }
    // A missing identity file is named.
    let dir = std::env::temp_dir().join(format!("faceretarget-identity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(repo_root().join("rigs/ict-face-identity.toml"))
        .unwrap()
        .replace("identity005", "identity099")
        // An absolute root, so the copy resolves from anywhere.
        .replace("../../shared", &repo_root().join("../shared").display().to_string());
    let manifest = dir.join("bad.toml");
    std::fs::write(&manifest, text).unwrap();
    let err = Manifest::load(&manifest).unwrap_err().to_string();
    assert!(err.contains("identity099.obj"), "{err}");
}

#[test]
fn lower_face_shapes_of_the_real_rigs_are_mouth_and_jaw() {
    if data_dir().is_none() {
        return;
    }
    for manifest in ["ict-face-mouth.toml", "makehuman-arkit.toml", "makehuman-expressions.toml"] {
        let rig = load(manifest);
        let lower = blendshape::layout::lower_face_shapes(&rig);
        let mut listed = Vec::new();
        for (name, &is_lower) in rig.shape_names().zip(&lower) {
            let key = blendshape::channel_key(name).base;
            if is_lower {
                listed.push(name);
            }
            if key.starts_with("jawopen") || key.starts_with("mouthsmile") || key == "mouthopen" {
                assert!(is_lower, "{manifest}: {name} should be lower-face");
            }
            if key.starts_with("eyeblink") || key.starts_with("brow") || key.contains("eyebrow") {
                assert!(!is_lower, "{manifest}: {name} should not be lower-face");
            }
        }
        eprintln!("{manifest}: lower-face shapes {listed:?}");
        assert!(listed.len() >= 5 && listed.len() < rig.shape_count(), "{manifest}: {listed:?}");
    }
}
