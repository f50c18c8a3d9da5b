//! Experiment (issue #18, step 3, the patch with its context): a ReenactNet whose patch branch
//! decodes one region's patch of each rig from the whole face's shared code
//! (`ReenactNetConfig::patch_size`), against the bundle's whole-face network and the
//! patch-only network, where the region's expression shows.
//!
//! For a fitted bundle (`fit --out DIR`): finds and pairs both rigs' regions, builds the
//! region's patch datasets beside the bundle's jitter-free ReenactNet datasets (same poses,
//! seed and frames: `DIR/data/{source,target}-still-patch-R-S`, shared with `patch_reenact`),
//! trains the network on both with the recipe's settings and the bundle's seed
//! (`DIR/models/reenactnet-context-R-S`), all resumable. Then on each take (names as ground
//! truth), for the new network and the bundle's:
//! - the whole face as `patch_reenact` measures it: the shared latent (paired / unpaired) and
//!   `D_t(E(I_s))` against the ground-truth target render where the expression shows;
//! - the region's patch where its expression shows, against the ground-truth target patch:
//!   the patch branch's `D^p_t(E(I_s))`, each network's whole-face reenactment resampled into
//!   the patch's box (bilinear), the patch-only network's `D_t(E(P_s))` when
//!   `models/reenactnet-patch-R-S` exists, the neutral patch; and the patch branch's own
//!   target frames `D^p_t(E(I_t))`, what it draws when the code is right.
//!
//! `cargo run --release -p retarget --example context_reenact -- DIR mouth|left-eye|right-eye SIDE TAKE...`

use autoenc::{Identity, Reenactor};
use retarget::dataset::{Dataset, View};
use retarget::fit::{Bundle, Role};
use retarget::pipeline::{latent_agreement, train_reenact_with_patches, RunOptions};
use retarget::regions::{find_regions, pair_regions, FacialPart};
use std::path::{Path, PathBuf};

#[path = "common/patches.rs"]
mod patches;
use patches::{patch_dataset, where_it_shows};

fn main() -> retarget::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        eprintln!("usage: context_reenact BUNDLE_DIR mouth|left-eye|right-eye SIDE TAKE...");
        std::process::exit(2);
    }
    let dir = PathBuf::from(&args[1]);
    let part: FacialPart = args[2].parse()?;
    let side: usize = args[3].parse().map_err(|_| retarget::Error::Input(format!("side `{}`", args[3])))?;
    let bundle = Bundle::open(&dir)?;
    let (source_spec, source) = bundle.rig(Role::Source, None)?;
    let (target_spec, target) = bundle.rig(Role::Target, None)?;
    let view: View = bundle.file.view.parse()?;
    let started = std::time::Instant::now();
    let (regions_s, regions_t) = (find_regions(&source, &view, 3)?, find_regions(&target, &view, 3)?);
    let pairs = pair_regions(&regions_s, &regions_t)?;
    let which = part.find(&regions_s)?;
    let (patch_view_s, patch_view_t) =
        (regions_s[which].view(&view, side), regions_t[pairs[which]].view(&view, side));
    let recipe = bundle.recipe()?;
    let seed = bundle.file.seed;
    let kind = format!("{}-{side}", args[2]);
    let patch_data = |rig, spec, patch, name: &str| {
        patch_dataset(&dir, &recipe, seed, (rig, spec), patch, &format!("{name}-still-patch-{kind}"))
    };
    let patches_s = patch_data(&source, &source_spec, patch_view_s, "source")?;
    let patches_t = patch_data(&target, &target_spec, patch_view_t, "target")?;
    let whole_s = Dataset::open(&dir.join("data").join("source-still"))?;
    let whole_t = Dataset::open(&dir.join("data").join("target-still"))?;
    println!("datasets: {:.0} s", started.elapsed().as_secs_f64());
    let model = dir.join("models").join(format!("reenactnet-context-{}-{side}", args[2]));
    let mut config = recipe.scale.reenact_config(seed);
    config.align_source = recipe.align_source;
    config.network.patch_size = Some(side);
    let run = RunOptions { resume: true, ..Default::default() };
    let summary = train_reenact_with_patches(
        &whole_s,
        &whole_t,
        [&patches_s, &patches_t],
        config,
        recipe.reenact_steps,
        &model,
        &run,
    )?;
    println!(
        "context ReenactNet: {} steps, {:.0} images/s; {:.0} s in all",
        summary.steps,
        summary.images_per_second,
        started.elapsed().as_secs_f64()
    );

    let device = trainkit::cpu_device();
    let context = Reenactor::load(&model.join("checkpoint.ckpt"), &device)?;
    let whole = Reenactor::load(&bundle.models().reenact, &device)?;
    let patch_only_dir = dir.join("models").join(format!("reenactnet-patch-{}-{side}", args[2]));
    let patch_only = patch_only_dir
        .join("checkpoint.ckpt")
        .exists()
        .then(|| Reenactor::load(&patch_only_dir.join("checkpoint.ckpt"), &device))
        .transpose()?;
    let crop = raster::Crop::covering(patch_view_t.window.expect("a patch view"), 1.0, side, side)
        .map_err(|e| retarget::Error::Settings(e.to_string()))?;
    let truth = retarget::eval::GroundTruth::by_names(&source, &target);
    println!("take | network | latent paired / unpaired | whole-face MAE where it shows (neutral's)");
    let mut patch_rows = Vec::new();
    for take_path in &args[4..] {
        let take = retarget::read_take(Path::new(take_path), 60.0, &source)?;
        let name =
            Path::new(take_path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let mut renderer = raster::Renderer::new();
        let render_all =
            |view: View, rig: &blendshape::Rig, target_side: bool, renderer: &mut raster::Renderer| {
                let on = view.on(rig);
                let mut weights = vec![0.0; target.shape_count()];
                (0..take.on_rig.frame_count())
                    .map(|f| {
                        let w = if target_side {
                            truth.map.apply(take.on_rig.frame(f), &mut weights);
                            weights.as_slice()
                        } else {
                            take.on_rig.frame(f)
                        };
                        on.render(renderer, w, None)
                    })
                    .collect::<retarget::Result<Vec<_>>>()
            };
        let images_s = render_all(view, &source, false, &mut renderer)?;
        let images_t = render_all(view, &target, true, &mut renderer)?;
        let truth_patches = render_all(patch_view_t, &target, true, &mut renderer)?;
        let rest = vec![0.0; target.shape_count()];
        let neutral = view.on(&target).render(&mut renderer, &rest, None)?;
        let neutral_patch = patch_view_t.on(&target).render(&mut renderer, &rest, None)?;

        let mut resampled = Vec::new();
        for (label, net) in [("context", &context), ("whole (fit's)", &whole)] {
            let codes_s = net.encode_rgb(&images_s, Identity::Source)?;
            let codes_t = net.encode_rgb(&images_t, Identity::Target)?;
            let latent = latent_agreement(&codes_s, &codes_t);
            let reenacted = net.translate_rgb(&images_s, Identity::Target)?;
            let (ours, still) = where_it_shows(&images_t, &reenacted, &neutral);
            println!(
                "{name} | {label} | {:.3} / {:.3} | {ours:.4} ({still:.4})",
                latent.paired, latent.unpaired
            );
            let into_patch: Vec<Vec<u8>> =
                reenacted.iter().map(|image| resample_into_patch(image, view.size, &crop, side)).collect();
            resampled.push((format!("{label}, whole face resampled"), into_patch));
        }
        let mut drawn = vec![(
            "context, patch branch D^p_t(E(I_s))".to_string(),
            context.translate_patch_rgb(&images_s, Identity::Target)?,
        )];
        drawn.extend(resampled);
        if let Some(net) = &patch_only {
            let source_patches = render_all(patch_view_s, &source, false, &mut renderer)?;
            drawn.push((
                "patch-only network D_t(E(P_s))".into(),
                net.translate_rgb(&source_patches, Identity::Target)?,
            ));
        }
        // The branch when the code is right: the target's own frames.
        drawn.push((
            "context, patch branch on the target's own frames D^p_t(E(I_t))".into(),
            context.reconstruct_patch_rgb(&images_t, Identity::Target)?,
        ));
        for (label, patches) in drawn {
            let (ours, still) = where_it_shows(&truth_patches, &patches, &neutral_patch);
            patch_rows.push(format!("{name} | {label} | {ours:.4} ({still:.4})"));
        }
    }
    println!("\ntake | patch drawn by | patch MAE where it shows (neutral patch's)");
    for row in patch_rows {
        println!("{row}");
    }
    Ok(())
}

/// The whole-frame image (`whole_side²`, interleaved RGB) bilinearly resampled at the centres
/// of the crop's `side²` patch pixels: what the whole-face network draws inside the patch box.
fn resample_into_patch(image: &[u8], whole_side: usize, crop: &raster::Crop, side: usize) -> Vec<u8> {
    let mut patch = Vec::with_capacity(3 * side * side);
    let at = |x: usize, y: usize, c: usize| image[3 * (y * whole_side + x) + c] as f32;
    let last = (whole_side - 1) as f32;
    for j in 0..side {
        for i in 0..side {
            // Patch pixel centre → frame units → the whole image's pixel coordinates.
            let u = (crop.x as f32 + i as f32 + 0.5) / crop.full_width as f32;
            let v = (crop.y as f32 + j as f32 + 0.5) / crop.full_height as f32;
            let (x, y) = (
                (u * whole_side as f32 - 0.5).clamp(0.0, last),
                (v * whole_side as f32 - 0.5).clamp(0.0, last),
            );
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(whole_side - 1), (y0 + 1).min(whole_side - 1));
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            for c in 0..3 {
                let top = at(x0, y0, c) * (1.0 - fx) + at(x1, y0, c) * fx;
                let bottom = at(x0, y1, c) * (1.0 - fx) + at(x1, y1, c) * fx;
                patch.push((top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    patch
}
