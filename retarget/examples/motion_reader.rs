//! Issue #45, idea 1 (a): no ReenactNet at all. The target's BPNet learns to read the target's
//! motion images (each pixel: where the surface there moved from the rig's own neutral,
//! `ImageEncoding::Motion`), then reads the source's motion images of a take as they are —
//! both rigs framed by their expressive regions, so their layouts roughly agree. Scored on a
//! suite beside the baselines, with the same reader on the target's own motion images of the
//! ground truth as its bound.
//!
//! ```sh
//! cargo run --release -p retarget --example motion_reader -- \
//!     rigs/ict-face-mouth.toml rigs/makehuman-arkit.toml ../shared/data SEED OUT
//! ```

use blendshape::{Animation, Profile, Rig, Smoothing};
use bpnet::WeightPredictor;
use rayon::prelude::*;
use retarget::dataset::{DatasetSpec, FrameSource};
use retarget::eval::GroundTruth;
use retarget::method::Retargeter;
use retarget::recipe::{PoseSource, Recipe};
use retarget::retargeter::post_process;
use retarget::train::{load_bpnet, train_bpnet, Images, RunOptions};
use retarget::view::{ImageEncoding, RelativeJitter, View};
use retarget::{RigSpec, SourceTake};
use std::path::{Path, PathBuf};

/// Reads motion images of `rig` with a target BPNet; `truth` maps a source take onto the
/// rig first (the bound), `None` reads the source's own motion images (the method).
struct MotionReader<'a> {
    name: String,
    rig: &'a Rig,
    view: View,
    /// The rig's patch view the BPNet reads beside the face, if it has a patch tower.
    patch: Option<View>,
    /// Registration of this rig's motion images onto the target's layout.
    alignment: Option<autoenc::align::Alignment>,
    bpnet: &'a WeightPredictor,
    truth: Option<&'a GroundTruth>,
    target: &'a Rig,
    neutral: Vec<f32>,
}

impl<'a> MotionReader<'a> {
    fn read(&self, frames: &[Vec<f32>]) -> retarget::Result<Vec<Vec<f32>>> {
        let render = |view: &View| -> retarget::Result<Vec<Vec<u8>>> {
            let on = view.on(self.rig);
            frames.par_iter().map_init(raster::Renderer::new, |r, w| on.render(r, w, None)).collect()
        };
        let mut images = render(&self.view)?;
        if let Some(alignment) = &self.alignment {
            images = images.iter().map(|i| aligned(i, self.view.size, alignment)).collect();
        }
        let patches = self.patch.as_ref().map(render).transpose()?;
        let mut out = Vec::with_capacity(images.len());
        for (c, chunk) in images.chunks(64).enumerate() {
            let patches = patches.as_ref().map(|p| &p[64 * c..64 * c + chunk.len()]);
            out.extend(self.bpnet.predict_rgb(chunk, patches)?);
        }
        Ok(out)
    }
}

impl Retargeter for MotionReader<'_> {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn retarget(&self, take: &SourceTake) -> retarget::Result<Animation> {
        let weights = take.weights();
        let k = weights.channels().len();
        let mut frames: Vec<Vec<f32>> = weights.values().chunks(k).map(<[f32]>::to_vec).collect();
        if let Some(truth) = self.truth {
            frames = frames
                .iter()
                .map(|w| {
                    let mut t = vec![0.0; self.target.shape_count()];
                    truth.map.apply(w, &mut t);
                    t
                })
                .collect();
        }
        let read = self.read(&frames)?.concat();
        let names: Vec<String> = self.target.shape_names().map(str::to_string).collect();
        let raw = weights.with_channels(names, read)?;
        let (_, done) = post_process(&raw, &self.neutral, &Profile::default(), Smoothing::DEFAULT)?;
        Ok(done)
    }
}

/// A motion image byte's motion ([`retarget::view::encode_motion`] undone).
fn decode_motion(byte: u8) -> f32 {
    let share = (byte as f32 - 127.5) / 127.5;
    share * share.abs() * retarget::view::MOTION_RANGE
}

/// `image` (`side`² motion bytes) resampled onto the aligned layout: each aligned pixel samples
/// the original bilinearly (still outside it), its motion rescaled to the aligned image's units.
fn aligned(image: &[u8], side: usize, alignment: &autoenc::align::Alignment) -> Vec<u8> {
    let decoded: Vec<f32> = image.iter().map(|&b| decode_motion(b)).collect();
    let at = |x: i64, y: i64, c: usize| -> f32 {
        if x < 0 || y < 0 || x >= side as i64 || y >= side as i64 {
            return 0.0;
        }
        decoded[(y as usize * side + x as usize) * 3 + c]
    };
    let (cols, rows) = (alignment.columns, alignment.rows);
    let mut out = vec![0u8; image.len()];
    for v in 0..side {
        for u in 0..side {
            let x = cols.scale * (u as f32 + 0.5) + cols.offset - 0.5;
            let y = rows.scale * (v as f32 + 0.5) + rows.offset - 0.5;
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            for c in 0..3 {
                let m = at(x0, y0, c) * (1.0 - fx) * (1.0 - fy)
                    + at(x0 + 1, y0, c) * fx * (1.0 - fy)
                    + at(x0, y0 + 1, c) * (1.0 - fx) * fy
                    + at(x0 + 1, y0 + 1, c) * fx * fy;
                let scale = if c == 1 { rows.scale } else { cols.scale };
                out[(v * side + u) * 3 + c] = retarget::view::encode_motion(m / scale);
            }
        }
    }
    out
}

/// `view` shaded (what regions are found on).
fn recipe_view(view: &View) -> View {
    View { encoding: ImageEncoding::LinearRgb8, ..*view }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (source, target, suite, seed, out, variant) = match &args[..] {
        [source, target, suite, seed, out] => (source, target, suite, seed, out, None),
        [source, target, suite, seed, out, variant] => {
            (source, target, suite, seed, out, Some(variant.as_str()))
        }
        _ => return Err("usage: motion_reader SOURCE TARGET SUITE SEED OUT [PATCH|align]".into()),
    };
    let align = variant == Some("align");
    let patch =
        variant.filter(|v| *v != "align").map(str::parse::<retarget::regions::FacialPart>).transpose()?;
    let (source_spec, target_spec): (RigSpec, RigSpec) = (source.parse()?, target.parse()?);
    let (source, target) = (source_spec.load()?, target_spec.load()?);
    let seed: u64 = seed.parse()?;
    let out = PathBuf::from(out);
    let recipe = Recipe { seed, ..Recipe::recommended() };
    let view = View { encoding: ImageEncoding::Motion, ..recipe.view() };
    let target_space = target_spec.expression_space(&target)?;
    let poses = recipe.bpnet.poses;
    let frames = match poses.from {
        PoseSource::Sampled => FrameSource::Sampled(target_space.clone()),
        PoseSource::Mixture(m) => FrameSource::Mixture(target_space.clone(), m),
    };
    let spec = DatasetSpec {
        frames: poses.frames,
        seed,
        view: view.with_jitter(RelativeJitter::default().scaled(poses.jitter)),
    };
    let run = RunOptions { resume: true, ..RunOptions::default() };
    let started = std::time::Instant::now();
    let data = run.build_dataset(&target, &frames, &spec, &out.join("data/bpnet-target-motion"), "motion")?;
    // Regions are found on shaded renders; each rig's patch shows its own box of the part, so a
    // patch's motion is measured in units of that rig's box.
    let patch_views = patch
        .map(|part| {
            let recipe = retarget::regions::PatchRecipe { part, side: recipe.size };
            let rigs = retarget::Pair { source: &source, target: &target };
            recipe.paired_views(rigs, &recipe_view(&view), &out.join("regions.png"))
        })
        .transpose()?
        .map(|p| p.map(|v| View { encoding: ImageEncoding::Motion, ..v }));
    let patch_data = match &patch_views {
        Some(views) => {
            let spec = DatasetSpec { view: views.target.with_jitter(spec.view.jitter), ..spec.clone() };
            Some(run.build_dataset(
                &target,
                &frames,
                &spec,
                &out.join("data/bpnet-target-motion-patch"),
                "patch",
            )?)
        }
        None => None,
    };
    let alignment = if align {
        let space = source_spec.expression_space(&source)?;
        let frames = match poses.from {
            PoseSource::Sampled => FrameSource::Sampled(space),
            PoseSource::Mixture(m) => FrameSource::Mixture(space, m),
        };
        let source_data =
            run.build_dataset(&source, &frames, &spec, &out.join("data/bpnet-source-motion"), "source")?;
        let alignment = autoenc::align::register(&source_data, &data)?;
        eprintln!("alignment: {alignment:?}");
        Some(alignment)
    } else {
        None
    };
    eprintln!("datasets: {:.0} s", started.elapsed().as_secs_f64());
    let dir = out.join("models/bpnet-target-motion");
    let config = recipe.bpnet_config(&target);
    let images = match &patch_data {
        Some(p) => Images::with_patch(&data, p),
        None => Images::whole(&data),
    };
    let summary = train_bpnet(&target, &[images], config, recipe.bpnet.steps, &dir, &run)?;
    eprintln!("BPNet: {:.0} s, {summary:?}", started.elapsed().as_secs_f64());
    let bpnet = load_bpnet(&dir.join("checkpoint.ckpt"), &target)?;
    let truth = GroundTruth::by_names(&source, &target);
    let reader = |name: &str, rig, patch, alignment, truth| -> retarget::Result<MotionReader> {
        let mut r = MotionReader {
            name: name.into(),
            rig,
            view,
            patch,
            alignment,
            bpnet: &bpnet,
            truth,
            target: &target,
            neutral: Vec::new(),
        };
        r.neutral = r.read(&[vec![0.0; r.rig.shape_count()]])?.remove(0);
        Ok(r)
    };
    let ours = reader("motion reader", &source, patch_views.map(|p| p.source), alignment, None)?;
    let bound = reader("motion reader on truth", &target, patch_views.map(|p| p.target), None, Some(&truth))?;
    let space = source_spec.expression_space(&source)?;
    let found = retarget::suite::collect_takes(&[PathBuf::from(suite)], &source, &space, 60.0, 7)?;
    let report_dir = out.join("suite");
    let spec = retarget::suite::SuiteSpec {
        source: &source,
        target: &target,
        pose_space: &space,
        truth: &truth,
        rbf_poses: vec![31, 22],
        models: None,
        methods: vec![&ours, &bound],
        seed: 7,
        smoothing: Smoothing::DEFAULT,
        profile: None,
        out: &report_dir,
    };
    let report = retarget::suite::evaluate_suite(&spec, &found, |i, take| {
        eprintln!("[{}] {} ({} frames)", i + 1, take.name, take.take.frame_count())
    })?;
    print!("{}", report.text_table());
    eprintln!("total {:.0} s; report {}", started.elapsed().as_secs_f64(), Path::new(&report_dir).display());
    Ok(())
}
