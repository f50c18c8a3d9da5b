//! The `commands` target of `cargo xtask fuzz`: the release `faceretarget` run on mutated
//! inputs — a fitted bundle (its `retargeter.json` or a checkpoint), a rig manifest and its OBJ
//! files, a character GLB, takes (CSV, JSON), a calibration profile and a `--config` file — each
//! under a 4 GiB address-space limit (`prlimit`) and a time limit. A run passes when it ends with
//! a result (exit 0) or a typed error (exit 1, no panic) and every file that was there before it
//! is byte for byte as it was; anything else (a panic, an abort, a kill, a hang, an input
//! changed) is kept under `target/xtask/fuzz-commands/failures/` with its command line.
//!
//! Byte edits mostly stop at the parser. Half the runs on a JSON or TOML file edit values
//! instead and write the file back valid ([`mutate_values`]): a number made huge, negative or
//! fractional, a string made empty, long or a path elsewhere, a key removed, a value of another
//! type, an array emptied or grown — so the checks behind the parser (sizes, provenance, the
//! bundle's records against what they describe) are what the run reaches.

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The address space each run may take.
const MEMORY_LIMIT: &str = "--as=4294967296";

/// Seconds a run may take before it counts as a hang.
const TIME_LIMIT_S: &str = "120";

/// A command and the seed file it reads that a run mutates (relative to the seed folder).
struct Case {
    name: &'static str,
    args: &'static [&'static str],
    mutated: &'static [&'static str],
}

/// What the commands are run on: `{out}` is a fresh folder for outputs.
const CASES: &[Case] = &[
    Case {
        name: "retarget --model",
        args: &["retarget", "--model", "bundle", "--animation", "take.csv", "--out", "{out}/o.csv"],
        mutated: &["bundle/retargeter.json", "bundle/models/bpnet-source/checkpoint.ckpt", "take.csv"],
    },
    Case {
        name: "eval --model",
        args: &["eval", "--model", "bundle", "--animation", "take.json", "--out", "{out}/report"],
        mutated: &["bundle/retargeter.json", "bundle/models/bpnet-target/checkpoint.ckpt", "take.json"],
    },
    Case {
        name: "retarget --target manifest",
        args: &["retarget", "--target", "rig/r.toml", "--animation", "take.csv", "--out", "{out}/o.json"],
        mutated: &["rig/r.toml", "rig/neutral.obj", "rig/shapes/jawOpen.obj", "take.csv"],
    },
    Case {
        name: "retarget --target glb --profile",
        args: &[
            "retarget",
            "--target",
            "ben.glb",
            "--animation",
            "take.csv",
            "--profile",
            "profile.toml",
            "--out",
            "{out}/o.glb",
        ],
        mutated: &["ben.glb", "profile.toml", "take.csv"],
    },
    Case {
        name: "map",
        args: &["map", "--animation", "take.json", "--rig", "ben.glb", "--out", "{out}/m.csv"],
        mutated: &["take.json", "ben.glb"],
    },
    Case {
        name: "sample --rig manifest",
        args: &["sample", "--rig", "rig/r.toml", "--frames", "3", "--out", "{out}/s.csv"],
        mutated: &["rig/r.toml", "rig/neutral.obj", "rig/shapes/jawOpen.obj"],
    },
    Case {
        name: "render",
        args: &[
            "render",
            "--rig",
            "ben.glb",
            "--animation",
            "take.csv",
            "--frame",
            "2",
            "--size",
            "32",
            "--out",
            "{out}/r.png",
        ],
        mutated: &["ben.glb", "take.csv"],
    },
    Case {
        name: "--config",
        args: &["--config", "config.toml", "sample", "--rig", "builtin:ada", "--out", "{out}/c.csv"],
        mutated: &["config.toml"],
    },
];

/// Tokens a hostile edit puts into text files.
const TOKENS: &[&str] = &[
    "-1",
    "0",
    "1e39",
    "-1e39",
    "NaN",
    "inf",
    "99999999999999999999",
    "4294967296",
    "\"",
    ",",
    "\n",
    "[",
    "]",
    "{",
    "}",
    "=",
    "../",
    "/dev/zero",
    "\u{0}",
    "é",
    "\r\n",
];

/// Makes the seed folder: a tiny bundle, a manifest rig of OBJ files, a character GLB, takes, a
/// profile and a config — again whenever the binary changed, whose bundles and files may differ.
fn seeds(binary: &Path, dir: &Path) -> Result<()> {
    let built = std::fs::metadata(binary).with_context(|| format!("{}", binary.display()))?;
    let stamp = format!("{} bytes, modified {:?}", built.len(), built.modified()?);
    if std::fs::read_to_string(dir.join("ready")).is_ok_and(|ready| ready == stamp) {
        return Ok(());
    }
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir.join("rig/shapes"))?;
    let run = |args: &[&str]| -> Result<()> {
        let status = Command::new(binary).args(args).current_dir(dir).output()?;
        if !status.status.success() {
            bail!("seeding `{}`: {}", args.join(" "), String::from_utf8_lossy(&status.stderr));
        }
        Ok(())
    };
    run(&["sample", "--rig", "builtin:ada", "--frames", "6", "--out", "take.csv"])?;
    run(&["sample", "--rig", "builtin:ada", "--frames", "6", "--out", "take.json"])?;
    run(&["export", "--rig", "builtin:ben", "--out", "ben.glb"])?;
    run(&[
        "fit",
        "--source",
        "builtin:ada",
        "--target",
        "builtin:ben",
        "--quality",
        "tiny",
        "--out",
        "bundle",
    ])?;
    let ben = blendshape::procedural::builtin("ben").context("the built-in rig")?.rig;
    blendshape::obj::write_obj(&dir.join("rig/neutral.obj"), ben.neutral(), ben.triangles(), None)?;
    for name in ["jawOpen", "eyeBlink"] {
        let mut w = vec![0.0; ben.shape_count()];
        w[ben.shape_index(name).context("a built-in shape")?] = 1.0;
        blendshape::obj::write_obj(
            &dir.join(format!("rig/shapes/{name}.obj")),
            &ben.evaluate(&w)?,
            ben.triangles(),
            None,
        )?;
    }
    std::fs::write(
        dir.join("rig/r.toml"),
        "name = \"r\"\n[mesh]\nobj = \"neutral.obj\"\n\n[[shapes]]\nformat = \"obj\"\ndir = \"shapes\"\n",
    )?;
    std::fs::write(
        dir.join("profile.toml"),
        "neutral_calibration = false\n[channels.jawOpen]\ngain = 1.5\noffset = -0.1\n[channels.eyeBlink]\nmin = 0.2\nmax = 0.8\n",
    )?;
    std::fs::write(dir.join("config.toml"), "[sample]\nframes = 4\nfps = 30\nseed = 3\n")?;
    std::fs::write(dir.join("ready"), stamp)?;
    Ok(())
}

/// `bytes` edited one to four times: text by hostile tokens, spans deleted or repeated, and
/// truncation; binary by flipped bytes, `0xff` runs and truncation.
fn mutate(bytes: &[u8], text: bool, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        let at = if out.is_empty() { 0 } else { rng.random_range(0..out.len()) };
        match rng.random_range(0..5) {
            0 if text => {
                let token = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
                let end = (at + rng.random_range(0..4)).min(out.len());
                out.splice(at..end, token.iter().copied());
            }
            0 => {
                let end = (at + 4).min(out.len());
                out.splice(at..end, [0xff; 4]);
            }
            1 => {
                let end = (at + rng.random_range(1..64)).min(out.len());
                out.drain(at..end);
            }
            2 => {
                let end = (at + rng.random_range(1..64)).min(out.len());
                let span = out[at..end].to_vec();
                out.splice(at..at, span);
            }
            3 => out.truncate(at),
            _ => {
                if let Some(b) = out.get_mut(at) {
                    *b ^= 1 << rng.random_range(0..8);
                }
            }
        }
    }
    out
}

/// `bytes` (a JSON or TOML file, by `name`'s extension) with one to three values edited and
/// written back in the same format; `None` for other files or ones that do not parse.
fn mutate_values(bytes: &[u8], name: &str, rng: &mut ChaCha8Rng) -> Option<Vec<u8>> {
    let text = std::str::from_utf8(bytes).ok()?;
    let toml_file = name.ends_with(".toml");
    let mut value: serde_json::Value = if toml_file {
        serde_json::to_value(text.parse::<toml::Table>().ok()?).ok()?
    } else if name.ends_with(".json") {
        serde_json::from_str(text).ok()?
    } else {
        return None;
    };
    for _ in 0..rng.random_range(1..=3) {
        let mut paths = Vec::new();
        value_paths(&value, &mut Vec::new(), &mut paths);
        if paths.is_empty() {
            break;
        }
        let path = paths[rng.random_range(0..paths.len())].clone();
        edit_value(&mut value, &path, toml_file, rng);
    }
    if toml_file {
        // TOML has no null: an edit that made one leaves the key out.
        strip_nulls(&mut value);
        toml::to_string(&value).ok().map(String::into_bytes)
    } else {
        serde_json::to_vec_pretty(&value).ok()
    }
}

/// One step into a JSON value: an object's key or an array's index.
#[derive(Clone)]
enum Step {
    Key(String),
    Index(usize),
}

/// Every node under `value` (the root excluded), as the steps that reach it.
fn value_paths(value: &serde_json::Value, at: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
    let children: Vec<(Step, &serde_json::Value)> = match value {
        serde_json::Value::Object(map) => map.iter().map(|(k, v)| (Step::Key(k.clone()), v)).collect(),
        serde_json::Value::Array(items) => {
            items.iter().enumerate().map(|(i, v)| (Step::Index(i), v)).collect()
        }
        _ => return,
    };
    for (step, child) in children {
        at.push(step);
        out.push(at.clone());
        value_paths(child, at, out);
        at.pop();
    }
}

/// Hostile numbers a value may become.
fn hostile_number(rng: &mut ChaCha8Rng) -> serde_json::Value {
    use serde_json::json;
    let numbers = [
        json!(0),
        json!(-1),
        json!(1),
        json!(4294967296u64),
        json!(u64::MAX),
        json!(-1e300),
        json!(1e300),
        json!(0.5),
    ];
    numbers[rng.random_range(0..numbers.len())].clone()
}

/// Replaces, removes or reshapes the node at `path`.
fn edit_value(root: &mut serde_json::Value, path: &[Step], toml_file: bool, rng: &mut ChaCha8Rng) {
    use serde_json::{json, Value};
    let Some((last, parent_path)) = path.split_last() else { return };
    let mut parent = &mut *root;
    for step in parent_path {
        parent = match (step, parent) {
            (Step::Key(k), Value::Object(map)) => map.get_mut(k).expect("a path found in this value"),
            (Step::Index(i), Value::Array(items)) => &mut items[*i],
            _ => return,
        };
    }
    if rng.random_range(0..6) == 0 {
        // Removed.
        match (last, parent) {
            (Step::Key(k), Value::Object(map)) => {
                map.remove(k);
            }
            (Step::Index(i), Value::Array(items)) => {
                items.remove(*i);
            }
            _ => {}
        }
        return;
    }
    let node = match (last, parent) {
        (Step::Key(k), Value::Object(map)) => map.get_mut(k),
        (Step::Index(i), Value::Array(items)) => items.get_mut(*i),
        _ => None,
    };
    let Some(node) = node else { return };
    let strings = ["", "../../../etc/passwd", "/dev/zero", "take.csv", "bundle", "\u{0}", "ö̈🙂", "NaN"];
    *node = match rng.random_range(0..5) {
        0 => hostile_number(rng),
        1 => Value::String(strings[rng.random_range(0..strings.len())].to_string()),
        2 => Value::String("x".repeat(rng.random_range(1..200_000))),
        3 => match node {
            Value::Array(items) if !items.is_empty() => {
                // Grown by repeating its first element, or emptied.
                if rng.random_bool(0.5) {
                    let first = items[0].clone();
                    let extra = rng.random_range(1..10_000);
                    items.extend(std::iter::repeat_n(first, extra));
                } else {
                    items.clear();
                }
                return;
            }
            Value::Number(n) => json!(n.as_f64().map_or(0.0, |v| -v)),
            _ => json!([]),
        },
        _ => [json!(true), json!({}), json!([0]), if toml_file { json!("") } else { Value::Null }]
            [rng.random_range(0..4)]
        .clone(),
    };
}

/// `value` with every null object entry and array element removed.
fn strip_nulls(value: &mut serde_json::Value) {
    match value {
        serde_json::Value::Object(map) => {
            map.retain(|_, v| !v.is_null());
            map.values_mut().for_each(strip_nulls);
        }
        serde_json::Value::Array(items) => {
            items.retain(|v| !v.is_null());
            items.iter_mut().for_each(strip_nulls);
        }
        _ => {}
    }
}

fn copy_tree(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        let target = to.join(entry.file_name());
        if entry.file_type()?.is_dir() {
            copy_tree(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), &target)?;
        }
    }
    Ok(())
}

/// Every file under `dir` and its bytes' FNV-1a hash.
fn snapshot(dir: &Path, into: &mut BTreeMap<PathBuf, u64>) -> Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if entry.file_type()?.is_dir() {
            snapshot(&entry.path(), into)?;
        } else {
            let hash = std::fs::read(entry.path())?
                .iter()
                .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
            into.insert(entry.path(), hash);
        }
    }
    Ok(())
}

/// What one round of the target found.
#[derive(Default)]
pub struct Round {
    /// Runs per case: (results, typed errors).
    pub outcomes: BTreeMap<&'static str, (u64, u64)>,
    /// Failures kept, with why.
    pub failures: Vec<String>,
}

/// Runs `runs` mutated cases with `seed`, the release binary built by the caller.
pub fn round(root: &Path, seed: u64, runs: usize) -> Result<Round> {
    let binary = root.join("target/release/faceretarget");
    let work = root.join("target/xtask/fuzz-commands");
    let seed_dir = work.join("seeds");
    seeds(&binary, &seed_dir)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut found = Round::default();
    for run in 0..runs {
        let case = &CASES[rng.random_range(0..CASES.len())];
        let scratch = work.join("run");
        let _ = std::fs::remove_dir_all(&scratch);
        copy_tree(&seed_dir, &scratch)?;
        let file = case.mutated[rng.random_range(0..case.mutated.len())];
        let path = scratch.join(file);
        let text = !file.ends_with(".ckpt") && !file.ends_with(".glb");
        let bytes = std::fs::read(&path)?;
        let structured = if rng.random_bool(0.5) { mutate_values(&bytes, file, &mut rng) } else { None };
        std::fs::write(&path, structured.unwrap_or_else(|| mutate(&bytes, text, &mut rng)))?;
        let mut before = BTreeMap::new();
        snapshot(&scratch, &mut before)?;
        let out = scratch.join("out");
        std::fs::create_dir_all(&out)?;
        let args: Vec<String> =
            case.args.iter().map(|a| a.replace("{out}", out.to_str().unwrap_or("out"))).collect();
        let output = Command::new("prlimit")
            .args([MEMORY_LIMIT, "--", "timeout", "-s", "KILL", TIME_LIMIT_S])
            .arg(&binary)
            .args(&args)
            .current_dir(&scratch)
            .output()
            .context("running prlimit and timeout (util-linux, coreutils)")?;
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        let mut after = BTreeMap::new();
        snapshot(&scratch, &mut after)?;
        let changed: Vec<String> = before
            .iter()
            .filter(|(p, h)| after.get(*p) != Some(h))
            .map(|(p, _)| p.strip_prefix(&scratch).unwrap_or(p).display().to_string())
            .collect();
        let why = match output.status.code() {
            _ if !changed.is_empty() => Some(format!("inputs changed: {}", changed.join(", "))),
            _ if stderr.contains("panicked") => Some("a panic".to_string()),
            Some(0) => None,
            Some(1) if stderr.starts_with("error: ") => None,
            Some(code) => Some(format!("exit {code}")),
            None => Some("killed by a signal (abort, memory limit or hang)".to_string()),
        };
        let entry = found.outcomes.entry(case.name).or_default();
        match (&why, output.status.code()) {
            (None, Some(0)) => entry.0 += 1,
            (None, _) => entry.1 += 1,
            (Some(why), _) => {
                let kept = work.join(format!("failures/seed{seed}-run{run}"));
                let _ = std::fs::remove_dir_all(&kept);
                std::fs::create_dir_all(work.join("failures"))?;
                std::fs::rename(&scratch, &kept)?;
                std::fs::write(
                    kept.join("command.txt"),
                    format!("faceretarget {}\nmutated: {file}\n", args.join(" ")),
                )?;
                std::fs::write(kept.join("stderr.txt"), &stderr)?;
                found.failures.push(format!("{}: {why} ({})", case.name, kept.display()));
            }
        }
    }
    Ok(found)
}
