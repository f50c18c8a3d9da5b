//! The assimp project's glTF test models (Debian's `assimp-testmodels`, which CI installs): valid
//! files, broken ones and glTF 1.0 ones, as other tools meet them. Every one is read as a rig or
//! refused with an error naming it, never a panic; the ones whose content is known read as that.

use blendshape::gltf::load_gltf;
use std::path::{Path, PathBuf};

const MODELS: &str = "/usr/share/assimp/models";

fn gltf_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            gltf_files(&path, out);
        } else if matches!(path.extension().and_then(|e| e.to_str()), Some("gltf" | "glb")) {
            out.push(path);
        }
    }
}

#[test]
fn assimp_test_models_are_read_or_refused_by_name() {
    let root = Path::new(MODELS);
    if !root.is_dir() {
        assert!(std::env::var_os("CI").is_none(), "CI installs assimp-testmodels, but {MODELS} is missing");
        eprintln!("skipped: {MODELS} is missing (apt install assimp-testmodels)");
        return;
    }
    let mut files = Vec::new();
    gltf_files(root, &mut files);
    assert!(files.len() >= 50, "{} glTF files under {MODELS}", files.len());
    let (mut read, mut refused) = (0, 0);
    for path in &files {
        let result = std::panic::catch_unwind(|| load_gltf(path, None));
        match result {
            Err(_) => panic!("{}: the reader panicked", path.display()),
            Ok(Ok(_)) => read += 1,
            Ok(Err(e)) => {
                let message = e.to_string();
                assert!(message.contains(&*path.to_string_lossy()), "{}: {message}", path.display());
                refused += 1;
            }
        }
    }
    assert!(read >= 10 && refused >= 20, "{read} read, {refused} refused");

    let model = |relative: &str| load_gltf(&root.join(relative), None);
    let cube = model("glTF2/glTF-Sample-Models/AnimatedMorphCube-glTF/AnimatedMorphCube.gltf").unwrap();
    assert_eq!((cube.vertex_count(), cube.shape_count()), (24, 2));
    let skin = model("glTF2/simple_skin/simple_skin.gltf").unwrap();
    assert_eq!(skin.vertex_count(), 10);
    for (relative, says) in [
        ("glTF/TwoBoxes/TwoBoxes.gltf", "glTF 1.0"),
        ("glTF/CesiumMilkTruck/CesiumMilkTruck.gltf", "glTF 1.0"),
        ("glTF/BoxTextured-glTF-Binary/BoxTextured.glb", "glTF 1.0"),
        ("glTF2/draco/2CylinderEngine.gltf", "KHR_draco_mesh_compression"),
        ("glTF2/IndexOutOfRange/IndexOutOfRange.gltf", "index 255 past 24 vertices"),
        ("glTF2/MissingBin/BoxTextured.gltf", "BoxTextured0.bin"),
        ("glTF2/glTF-Asset-Generator/Mesh_PrimitiveMode/Mesh_PrimitiveMode_00.gltf", "only triangles"),
        ("glTF2/RecursiveNodes/RecursiveNodes.gltf", "no mesh"),
        ("glTF2/wrongTypes/badNumber.gltf", "not a number"),
    ] {
        let message = model(relative).err().unwrap_or_else(|| panic!("{relative} was read")).to_string();
        assert!(message.contains(says), "{relative}: {message}");
    }
}
