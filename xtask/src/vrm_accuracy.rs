//! `cargo run --release -p xtask -- vrm-accuracy [--seeds 1,2,3]` (release: the networks run in
//! it): how much of an ARKit performance reaches a VRM
//! avatar's expressions, on a head where the answer is known.
//!
//! The avatar is the MakeHuman ARKit head (`rigs/makehuman-arkit.toml`) written as a VRM 1.0 whose
//! eighteen preset expressions are combinations of its ARKit shapes ([`EXPRESSIONS`], as an avatar
//! maker builds `aa`, `happy` or `surprised` from the shapes a head has). `faceretarget fit
//! --source rigs/ict-face-mouth.toml --target avatar.vrm --seed S` is run for each seed, and every
//! take of the suite (`../shared/data` and the generated styles, as `eval --suite` collects them)
//! is retargeted onto the expressions. The truth is the mesh the take gives the same head through
//! its ARKit shapes by name; an expression weight vector is scored by the mesh it gives
//! (each expression's binds summed onto the ARKit shapes, as a VRM runtime mixes them), with the
//! scoring `eval --suite` uses (`retarget::eval::score`, the face parts of the ARKit head). Beside
//! the networks: the neutral, RBF cross-mapping on 31 poses each paired with its best expression
//! weights, and two ceilings — the least-squares projection of each frame's truth onto the
//! expressions' span, and the best weights in [0, 1].
//!
//! Prints a Markdown table (also `target/xtask/vrm-accuracy/vrm-accuracy.md`); the fits are kept
//! under `target/xtask/vrm-accuracy/fit-sS` and reused when present.

use anyhow::{bail, Context, Result};
use blendshape::rbf::RbfMap;
use blendshape::{Animation, Manifest, Rig, WeightPolicy};
use retarget::eval::{score, GroundTruth, Jitter, Score};
use retarget::fit::{Bundle, Role};
use retarget::method::Method;
use retarget::parts::FaceParts;
use retarget::retargeter::RetargetOptions;
use retarget::suite::{collect_takes, summarise, take_scores, TakeSummary};
use retarget::{Pair, RigSpec};
use serde_json::json;
use std::path::Path;

/// The avatar's expressions: VRM 1.0's presets, each a mix of the head's ARKit shapes.
pub const EXPRESSIONS: &[(&str, &[(&str, f32)])] = &[
    ("aa", &[("jawOpen", 0.8), ("mouthStretchLeft", 0.2), ("mouthStretchRight", 0.2)]),
    (
        "ih",
        &[
            ("jawOpen", 0.25),
            ("mouthStretchLeft", 0.5),
            ("mouthStretchRight", 0.5),
            ("mouthSmileLeft", 0.2),
            ("mouthSmileRight", 0.2),
        ],
    ),
    ("ou", &[("jawOpen", 0.3), ("mouthPucker", 0.8), ("mouthFunnel", 0.4)]),
    (
        "ee",
        &[
            ("jawOpen", 0.2),
            ("mouthStretchLeft", 0.6),
            ("mouthStretchRight", 0.6),
            ("mouthUpperUpLeft", 0.3),
            ("mouthUpperUpRight", 0.3),
        ],
    ),
    ("oh", &[("jawOpen", 0.5), ("mouthFunnel", 0.7)]),
    ("blink", &[("eyeBlinkLeft", 1.0), ("eyeBlinkRight", 1.0)]),
    ("blinkLeft", &[("eyeBlinkLeft", 1.0)]),
    ("blinkRight", &[("eyeBlinkRight", 1.0)]),
    (
        "happy",
        &[
            ("mouthSmileLeft", 1.0),
            ("mouthSmileRight", 1.0),
            ("cheekSquintLeft", 0.6),
            ("cheekSquintRight", 0.6),
            ("eyeSquintLeft", 0.4),
            ("eyeSquintRight", 0.4),
        ],
    ),
    (
        "angry",
        &[
            ("browDownLeft", 1.0),
            ("browDownRight", 1.0),
            ("noseSneerLeft", 0.5),
            ("noseSneerRight", 0.5),
            ("mouthFrownLeft", 0.5),
            ("mouthFrownRight", 0.5),
        ],
    ),
    (
        "sad",
        &[("browInnerUp", 0.8), ("mouthFrownLeft", 0.7), ("mouthFrownRight", 0.7), ("mouthShrugLower", 0.3)],
    ),
    (
        "relaxed",
        &[("mouthSmileLeft", 0.4), ("mouthSmileRight", 0.4), ("eyeBlinkLeft", 0.3), ("eyeBlinkRight", 0.3)],
    ),
    (
        "surprised",
        &[
            ("browInnerUp", 1.0),
            ("browOuterUpLeft", 1.0),
            ("browOuterUpRight", 1.0),
            ("eyeWideLeft", 1.0),
            ("eyeWideRight", 1.0),
            ("jawOpen", 0.3),
        ],
    ),
    ("lookUp", &[("eyeLookUpLeft", 1.0), ("eyeLookUpRight", 1.0)]),
    ("lookDown", &[("eyeLookDownLeft", 1.0), ("eyeLookDownRight", 1.0)]),
    ("lookLeft", &[("eyeLookOutLeft", 1.0), ("eyeLookInRight", 1.0)]),
    ("lookRight", &[("eyeLookInLeft", 1.0), ("eyeLookOutRight", 1.0)]),
    ("neutral", &[]),
];

/// RBF's paired poses (the paper's k).
const RBF_POSES: usize = 31;
/// The seed of the suite's generated takes and RBF's poses (`eval`'s default).
const SEED: u64 = 7;

/// A GLB's JSON and binary chunks.
pub fn glb_chunks(bytes: &[u8]) -> Result<(serde_json::Value, Vec<u8>)> {
    let length = |at: usize| -> Result<usize> {
        Ok(u32::from_le_bytes(bytes.get(at..at + 4).context("a short GLB")?.try_into()?) as usize)
    };
    let json_len = length(12)?;
    let json = serde_json::from_slice(bytes.get(20..20 + json_len).context("a short GLB")?)?;
    let bin = match bytes.len() > 20 + json_len {
        true => bytes.get(28 + json_len..).context("a short GLB")?.to_vec(),
        false => Vec::new(),
    };
    Ok((json, bin))
}

/// Writes the head as a VRM 1.0 avatar with [`EXPRESSIONS`] to `path`.
fn write_avatar(head: &Rig, path: &Path) -> Result<()> {
    let glb = path.with_extension("glb");
    blendshape::gltf::write_glb(head, None, &glb)?;
    let (mut json, bin) = glb_chunks(&std::fs::read(&glb)?)?;
    let names: Vec<&str> = head.shape_names().collect();
    let mut preset = serde_json::Map::new();
    for (name, binds) in EXPRESSIONS {
        let binds = binds
            .iter()
            .map(|(shape, weight)| {
                let index =
                    names.iter().position(|n| n == shape).with_context(|| format!("no shape {shape}"))?;
                Ok(json!({ "node": 0, "index": index, "weight": weight }))
            })
            .collect::<Result<Vec<_>>>()?;
        preset.insert(name.to_string(), json!({ "morphTargetBinds": binds }));
    }
    json["extensionsUsed"] = json!(["VRMC_vrm"]);
    json["extensions"] = json!({ "VRMC_vrm": {
        "specVersion": "1.0",
        "meta": { "name": "MakeHuman ARKit head", "authors": ["faceretarget xtask"],
                  "licenseUrl": "https://vrm.dev/licenses/1.0/" },
        "humanoid": { "humanBones": {} },
        "expressions": { "preset": preset },
    } });
    std::fs::write(path, blendshape::gltf::glb_bytes(&json, &bin))?;
    std::fs::remove_file(glb)?;
    Ok(())
}

/// `B`: the ARKit weights each of the avatar rig's shapes (expressions, in its order) sets at
/// full weight, one row per expression.
fn binds_matrix(avatar: &Rig, head: &Rig) -> Result<Vec<Vec<f64>>> {
    let names: Vec<&str> = head.shape_names().collect();
    avatar
        .shape_names()
        .map(|expression| {
            let (_, binds) = EXPRESSIONS
                .iter()
                .find(|(name, _)| *name == expression)
                .with_context(|| format!("the avatar has an expression {expression} it was not given"))?;
            let mut row = vec![0.0; names.len()];
            for (shape, weight) in binds.iter() {
                row[names.iter().position(|n| n == shape).expect("checked when written")] += *weight as f64;
            }
            Ok(row)
        })
        .collect()
}

/// The best expression weights for each frame's truth mesh: `G e = B A w` with `A = DᵀD` (the
/// head's shape offsets' inner products), `G = B A Bᵀ`; unconstrained (the projection onto
/// the expressions' span, by Cholesky with a tiny ridge: `blink` is `blinkLeft + blinkRight`
/// and `neutral` moves nothing) and in [0, 1] (projected Gauss–Seidel from the clamped
/// unconstrained solution).
struct Projection {
    b: Vec<Vec<f64>>,
    g: Vec<Vec<f64>>,
    ba: Vec<Vec<f64>>,
    cholesky: Vec<Vec<f64>>,
}

impl Projection {
    fn new(head: &Rig, b: Vec<Vec<f64>>) -> Result<Self> {
        let n = head.shape_count();
        let neutral = head.neutral();
        let offsets: Vec<Vec<[f32; 3]>> = (0..n)
            .map(|j| {
                let mut w = vec![0.0; n];
                w[j] = 1.0;
                let posed = head.evaluate(&w)?;
                Ok(posed.iter().zip(neutral).map(|(p, q)| [p[0] - q[0], p[1] - q[1], p[2] - q[2]]).collect())
            })
            .collect::<Result<_>>()?;
        let a: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| {
                        offsets[i]
                            .iter()
                            .zip(&offsets[j])
                            .map(|(p, q)| (p[0] * q[0] + p[1] * q[1] + p[2] * q[2]) as f64)
                            .sum()
                    })
                    .collect()
            })
            .collect();
        let ba: Vec<Vec<f64>> =
            b.iter().map(|row| (0..n).map(|j| (0..n).map(|i| row[i] * a[i][j]).sum()).collect()).collect();
        let g: Vec<Vec<f64>> = ba
            .iter()
            .map(|row| b.iter().map(|other| (0..n).map(|j| row[j] * other[j]).sum()).collect())
            .collect();
        let k = g.len();
        let trace: f64 = (0..k).map(|i| g[i][i]).sum();
        let ridge = 1e-9 * trace / k.max(1) as f64;
        let mut l = vec![vec![0.0; k]; k];
        for i in 0..k {
            for j in 0..=i {
                let s = g[i][j] + if i == j { ridge } else { 0.0 }
                    - (0..j).map(|m| l[i][m] * l[j][m]).sum::<f64>();
                l[i][j] = if i == j {
                    if s <= 0.0 {
                        bail!("the expressions' Gram matrix is not positive definite");
                    }
                    s.sqrt()
                } else {
                    s / l[j][j]
                };
            }
        }
        Ok(Self { b, g, ba, cholesky: l })
    }

    /// `B A w`.
    fn rhs(&self, truth: &[f32]) -> Vec<f64> {
        self.ba.iter().map(|row| row.iter().zip(truth).map(|(r, &w)| r * w as f64).sum()).collect()
    }

    fn unconstrained(&self, truth: &[f32]) -> Vec<f64> {
        let (l, k) = (&self.cholesky, self.g.len());
        let mut y = self.rhs(truth);
        for i in 0..k {
            y[i] = (y[i] - (0..i).map(|m| l[i][m] * y[m]).sum::<f64>()) / l[i][i];
        }
        for i in (0..k).rev() {
            y[i] = (y[i] - (i + 1..k).map(|m| l[m][i] * y[m]).sum::<f64>()) / l[i][i];
        }
        y
    }

    fn in_unit_box(&self, truth: &[f32]) -> Vec<f64> {
        let rhs = self.rhs(truth);
        let mut e: Vec<f64> = self.unconstrained(truth).iter().map(|v| v.clamp(0.0, 1.0)).collect();
        for _ in 0..500 {
            let mut moved = 0.0f64;
            for i in 0..e.len() {
                if self.g[i][i] <= 0.0 {
                    e[i] = 0.0;
                    continue;
                }
                let rest: f64 = (0..e.len()).filter(|&j| j != i).map(|j| self.g[i][j] * e[j]).sum();
                let next = ((rhs[i] - rest) / self.g[i][i]).clamp(0.0, 1.0);
                moved = moved.max((next - e[i]).abs());
                e[i] = next;
            }
            if moved < 1e-7 {
                break;
            }
        }
        e
    }

    /// The ARKit weights expression weights `e` set.
    fn arkit(&self, e: &[f64]) -> Vec<f32> {
        let n = self.b.first().map_or(0, Vec::len);
        (0..n).map(|j| self.b.iter().zip(e).map(|(row, &w)| row[j] * w).sum::<f64>() as f32).collect()
    }
}

/// An animation on the head's shapes from one ARKit weight vector per frame.
fn on_head(head: &Rig, frames: impl Iterator<Item = Vec<f32>>, fps: f32) -> Result<Animation> {
    let values: Vec<f32> = frames.flatten().collect();
    Ok(Animation::new(head.shape_names().map(str::to_string).collect(), fps, values)?)
}

pub fn vrm_accuracy(root: &Path) -> Result<()> {
    let mut seeds: Vec<u64> = vec![1, 2, 3];
    let mut args = std::env::args().skip(2);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--seeds" => {
                let list = args.next().context("--seeds takes a list such as 1,2,3")?;
                seeds = list.split(',').map(|s| s.trim().parse()).collect::<Result<_, _>>()?;
            }
            _ => bail!("usage: cargo xtask vrm-accuracy [--seeds 1,2,3]"),
        }
    }
    let shared = root.join("../shared/data");
    if !shared.is_dir() {
        bail!("vrm-accuracy needs the shared data beside the checkout ({})", shared.display());
    }
    let dir = root.join("target/xtask/vrm-accuracy");
    std::fs::create_dir_all(&dir)?;
    let head = Manifest::load(&root.join("rigs/makehuman-arkit.toml"))?;
    let avatar_path = dir.join("avatar.vrm");
    write_avatar(&head, &avatar_path)?;
    crate::run(
        std::process::Command::new("cargo").args(["build", "--release", "-p", "cli"]).current_dir(root),
    )?;
    let binary = root.join("target/release/faceretarget");
    let source_spec = "rigs/ict-face-mouth.toml";
    for &seed in &seeds {
        let out = dir.join(format!("fit-s{seed}"));
        if out.join("retargeter.json").is_file() {
            println!("vrm-accuracy: {} is fitted already", out.display());
            continue;
        }
        let started = std::time::Instant::now();
        crate::run(
            std::process::Command::new(&binary)
                .args(["fit", "--source", source_spec, "--target"])
                .arg(&avatar_path)
                .args(["--seed", &seed.to_string(), "--force", "--out"])
                .arg(&out)
                .current_dir(root),
        )?;
        println!("vrm-accuracy: seed {seed} fitted in {:.0} s", started.elapsed().as_secs_f64());
    }

    let source_spec: RigSpec =
        root.join(source_spec).display().to_string().parse().map_err(anyhow::Error::msg)?;
    let source = source_spec.load()?;
    let avatar_spec: RigSpec = avatar_path.display().to_string().parse().map_err(anyhow::Error::msg)?;
    let avatar = avatar_spec.load()?;
    let projection = Projection::new(&head, binds_matrix(&avatar, &head)?)?;
    let truth_map = GroundTruth::by_names(&source, &head).map;
    let parts = FaceParts::of(&head)?;
    let space = source_spec.expression_space(&source)?;
    let found = collect_takes(&[shared], &source, &space, 60.0, SEED)?;
    for (path, why) in &found.skipped {
        println!("skipped {}: {why}", path.display());
    }
    // RBF: the source's neutral and k − 1 sampled poses, each paired with the best expression
    // weights in [0, 1] for the mesh the pose gives the head by names.
    let n = space.names().len();
    let mut paired_source = vec![vec![0.0; n]];
    paired_source
        .extend(space.sample_poses(RBF_POSES - 1, SEED ^ 0x5eed).chunks(n.max(1)).map(<[f32]>::to_vec));
    let paired_target: Vec<Vec<f32>> = paired_source
        .iter()
        .map(|s| {
            let mut w = vec![0.0; head.shape_count()];
            truth_map.apply(s, &mut w);
            projection.in_unit_box(&w).iter().map(|&e| e as f32).collect()
        })
        .collect();
    let rbf = RbfMap::fit(&paired_source, &paired_target, 1e-6)?;
    let bundles: Vec<(u64, Bundle)> = seeds
        .iter()
        .map(|&s| Ok((s, Bundle::open(&dir.join(format!("fit-s{s}")))?)))
        .collect::<Result<_>>()?;
    let retargeters = bundles
        .iter()
        .map(|(s, b)| {
            b.check_rig(Role::Source, &source)?;
            Ok((*s, b.retargeter(Pair { source: &source, target: &avatar }, RetargetOptions::default())?))
        })
        .collect::<Result<Vec<_>>>()?;

    let ceiling = Method::Other("best expression weights (the span's projection)".into());
    let ceiling_box = Method::Other("best expression weights in [0, 1]".into());
    let mut summaries = Vec::new();
    for suite_take in &found.takes {
        let take = &suite_take.take;
        let weights = take.weights();
        let fps = weights.frame_rate();
        let frames = weights.frame_count();
        let truth = weights.map_to_rig(&truth_map, &head, (0.0, 1.0), WeightPolicy::Clamp)?;
        let mut rows: Vec<(Method, Animation)> = Vec::new();
        rows.push((
            Method::Neutral,
            on_head(&head, (0..frames).map(|_| vec![0.0; head.shape_count()]), fps)?,
        ));
        let rbf_frames = (0..frames).map(|f| {
            let mut e = vec![0.0; avatar.shape_count()];
            rbf.apply(weights.frame(f), &mut e);
            let e: Vec<f64> = e.iter().map(|&v| v.clamp(0.0, 1.0) as f64).collect();
            projection.arkit(&e)
        });
        rows.push((Method::Rbf { poses: RBF_POSES }, on_head(&head, rbf_frames, fps)?));
        for (seed, nets) in &retargeters {
            let ours = nets.run(take)?.animation;
            let arkit = (0..frames).map(|f| {
                let e: Vec<f64> = ours.frame(f).iter().map(|&v| v as f64).collect();
                projection.arkit(&e)
            });
            rows.push((Method::Other(format!("ours, seed {seed}")), on_head(&head, arkit, fps)?));
        }
        let span = (0..frames).map(|f| projection.arkit(&projection.unconstrained(truth.frame(f))));
        rows.push((ceiling.clone(), on_head(&head, span, fps)?));
        let boxed = (0..frames).map(|f| projection.arkit(&projection.in_unit_box(truth.frame(f))));
        rows.push((ceiling_box.clone(), on_head(&head, boxed, fps)?));
        let scores: Vec<Score> = rows
            .iter()
            .map(|(method, predicted)| Ok(score(method, &head, predicted, &truth, Some(&parts))?))
            .collect::<Result<_>>()?;
        summaries.push(TakeSummary {
            name: suite_take.name.clone(),
            origin: suite_take.origin.clone(),
            frames,
            mean_source_weight: weights.values().iter().sum::<f32>() / weights.values().len().max(1) as f32,
            scores: take_scores(&scores, Some(Jitter::of(&head, &truth)?), Some(&parts))?,
        });
        println!("vrm-accuracy: {} scored ({frames} frames)", suite_take.name);
    }

    let part_names: Vec<String> = parts.parts().iter().map(|p| p.kind.to_string()).collect();
    let mut md = format!(
        "# An ARKit performance on a VRM avatar's expressions\n\n\
         `cargo run --release -p xtask -- vrm-accuracy --seeds {}`: `fit --source rigs/ict-face-mouth.toml --target avatar.vrm \
         --seed S` (the MakeHuman ARKit head as a VRM 1.0 avatar with {} preset expressions made of its \
         ARKit shapes), every take of the suite retargeted onto the expressions and scored against the \
         mesh the take gives the same head by ARKit names. Share of the neutral's vertex error removed, \
         over the mesh and per face part (`still` = the take holds the part still: error over its range \
         of motion).\n\n",
        seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(","),
        EXPRESSIONS.len()
    );
    let header = |md: &mut String, first: &str| {
        md.push_str(&format!("| {first} | whole mesh | {} |\n", part_names.join(" | ")));
        md.push_str(&format!("|---|---:|{}\n", "---:|".repeat(part_names.len())));
    };
    for take in &summaries {
        md.push_str(&format!("## {} ({} frames)\n\n", take.name, take.frames));
        header(&mut md, "method");
        for s in &take.scores {
            let figures: Vec<String> = s.parts.iter().map(|p| p.figure.to_string()).collect();
            md.push_str(&format!(
                "| {} | {:.1}% | {} |\n",
                s.method.label(),
                100.0 * s.removed,
                figures.join(" | ")
            ));
        }
        md.push('\n');
    }
    md.push_str("## Over the suite\n\n");
    md.push_str(&format!(
        "| method | mean over parts and takes | whole mesh | worst take | {} |\n|---|---:|---:|---|{}\n",
        part_names.join(" | "),
        "---:|".repeat(part_names.len())
    ));
    for m in summarise(&summaries) {
        let parts: Vec<String> = m.parts.iter().map(|p| format!("{:.1}%", 100.0 * p.mean_removed)).collect();
        md.push_str(&format!(
            "| {} | {:.1}% | {:.1}% | {} {:.1}% | {} |\n",
            m.method.label(),
            100.0 * m.mean_removed_over_parts,
            100.0 * m.mean_removed,
            m.worst_take,
            100.0 * m.worst_removed,
            parts.join(" | ")
        ));
    }
    print!("{md}");
    let report = dir.join("vrm-accuracy.md");
    std::fs::write(&report, &md)?;
    println!("vrm-accuracy: written to {}", report.display());
    Ok(())
}
