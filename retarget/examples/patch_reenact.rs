//! Experiment (issue #18, step 3): a ReenactNet on one region's patches, against the bundle's
//! whole-face ReenactNet, on the figures `eval` prints before full runs.
//!
//! For a fitted bundle (`fit --out DIR`): finds and pairs both rigs' regions, builds the
//! region's patch datasets beside the bundle's jitter-free ReenactNet datasets (same poses,
//! seed and frames: `DIR/data/{source,target}-still-patch-R-S`), trains a ReenactNet on them with
//! the recipe's settings and the bundle's seed (`DIR/models/reenactnet-patch-R-S`), all
//! resumable. Then, on each take (names as ground truth), for the patch network and the
//! bundle's whole-face network:
//! - the shared latent: `E`'s codes of a frame's source render against those of its
//!   ground-truth target render, paired vs unpaired, over the target codes' spread;
//! - the reenactment: `D_t(E(I_s))` against the ground-truth target render where the
//!   expression shows (pixels differing from the target's neutral), beside the neutral render's.
//!
//! `cargo run --release -p retarget --example patch_reenact -- DIR REGION SIDE [--no-align] [--matched] TAKE...`
//! (REGION: `mouth`, `left-eye` or `right-eye`, the face's own sides — its left eye is on the
//! image's right — or `whole`, the bundle's own frames and datasets, to train the whole-face
//! network with other settings; SIDE: patch pixels (ignored for `whole`);
//! `--no-align` trains without `--align-source`, the paper's way, into `…-no-align`;
//! `--matched` crops the pair's `regions::matched_boxes` instead of each region's own box).

use autoenc::{Identity, Reenactor};
use retarget::dataset::{Dataset, View};
use retarget::fit::{Bundle, Role};
use retarget::pipeline::{latent_agreement, train_reenact, RunOptions};
use retarget::regions::{find_regions, pair_regions, FacialPart, Region};
use std::path::{Path, PathBuf};

#[path = "common/patches.rs"]
mod patches;
use patches::{patch_dataset, where_it_shows};

fn main() -> retarget::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        eprintln!("usage: patch_reenact BUNDLE_DIR mouth|left-eye|right-eye SIDE TAKE...");
        std::process::exit(2);
    }
    let dir = PathBuf::from(&args[1]);
    let flag = |name: &str| args[4..].iter().any(|a| a == name);
    let (align, matched) = (!flag("--no-align"), flag("--matched"));
    let takes: Vec<&String> = args.iter().skip(4).filter(|a| !a.starts_with("--")).collect();
    let whole = args[2] == "whole";
    let side: usize = args[3].parse().map_err(|_| retarget::Error::Input(format!("side `{}`", args[3])))?;
    let bundle = Bundle::open(&dir)?;
    let (source_spec, source) = bundle.rig(Role::Source, None)?;
    let (target_spec, target) = bundle.rig(Role::Target, None)?;
    let view: View = bundle.file.view.parse()?;
    let started = std::time::Instant::now();
    let (regions_s, regions_t) = (find_regions(&source, &view, 3)?, find_regions(&target, &view, 3)?);
    let pairs = pair_regions(&regions_s, &regions_t)?;
    let which = match args[2].as_str() {
        "whole" => FacialPart::Mouth.find(&regions_s)?,
        part => part.parse::<FacialPart>()?.find(&regions_s)?,
    };
    let (rs, rt): (&Region, &Region) = (&regions_s[which], &regions_t[pairs[which]]);
    if !whole {
        println!(
            "{} region: source box side {:.2}, target {:.2} (of the frame); {:.1} s",
            args[2],
            rs.bounds[2] - rs.bounds[0],
            rt.bounds[2] - rt.bounds[0],
            started.elapsed().as_secs_f64()
        );
    }
    let (view_s, view_t) = if whole {
        (view, view)
    } else if matched {
        let (boxes_s, boxes_t) = retarget::regions::matched_boxes(&regions_s, &regions_t, &pairs)?;
        println!("matched boxes: source {:?}, target {:?}", boxes_s[which], boxes_t[pairs[which]]);
        (view.windowed(boxes_s[which], side), view.windowed(boxes_t[pairs[which]], side))
    } else {
        (rs.view(&view, side), rt.view(&view, side))
    };
    view_s.validate()?;
    view_t.validate()?;
    let recipe = bundle.recipe()?;
    let seed = bundle.file.seed;
    let run = RunOptions { resume: true, ..Default::default() };
    let kind = format!("{}-{side}{}", args[2], if matched { "-matched" } else { "" });
    let patch_data = |rig, spec, patch, name: &str| {
        patch_dataset(&dir, &recipe, seed, (rig, spec), patch, &format!("{name}-still-patch-{kind}"))
    };
    let (data_s, data_t) = if whole {
        (
            Dataset::open(&dir.join("data").join("source-still"))?,
            Dataset::open(&dir.join("data").join("target-still"))?,
        )
    } else {
        (
            patch_data(&source, &source_spec, view_s, "source")?,
            patch_data(&target, &target_spec, view_t, "target")?,
        )
    };
    println!("datasets: {:.0} s", started.elapsed().as_secs_f64());
    let suffix = format!("{}{}", if align { "" } else { "-no-align" }, if matched { "-matched" } else { "" });
    let model = if whole {
        dir.join("models").join(format!("reenactnet-whole{suffix}"))
    } else {
        dir.join("models").join(format!("reenactnet-patch-{}-{side}{suffix}", args[2]))
    };
    let config = autoenc::ReenactTrainConfig {
        align_source: recipe.align_source && align,
        network: autoenc::ReenactNetConfig {
            image_size: view_s.size,
            ..recipe.scale.reenact_config(seed).network
        },
        ..recipe.scale.reenact_config(seed)
    };
    let summary = train_reenact(&data_s, &data_t, config, recipe.reenact_steps, &model, &run)?;
    println!(
        "patch ReenactNet: {} steps, {:.0} images/s; {:.0} s in all",
        summary.steps,
        summary.images_per_second,
        started.elapsed().as_secs_f64()
    );
    let device = trainkit::cpu_device();
    let patch_net = Reenactor::load(&model.join("checkpoint.ckpt"), &device)?;
    let whole_net = Reenactor::load(&bundle.models().reenact, &device)?;
    let truth = retarget::eval::GroundTruth::by_names(&source, &target);
    println!("take | network | latent paired / unpaired | reenacted MAE where it shows (neutral's)");
    for take_path in takes {
        let take = retarget::read_take(Path::new(take_path), 60.0, &source)?;
        let frames = take.on_rig.frame_count();
        let mut target_weights = vec![0.0; target.shape_count()];
        let poses: Vec<(Vec<f32>, Vec<f32>)> = (0..frames)
            .map(|f| {
                truth.map.apply(take.on_rig.frame(f), &mut target_weights);
                (take.on_rig.frame(f).to_vec(), target_weights.clone())
            })
            .collect();
        let trained = if whole { "whole-new" } else { "patch" };
        for (name, net, vs, vt) in [(trained, &patch_net, view_s, view_t), ("whole", &whole_net, view, view)]
        {
            let (on_s, on_t) = (vs.on(&source), vt.on(&target));
            let mut renderer = raster::Renderer::new();
            let mut images_s = Vec::new();
            let mut images_t = Vec::new();
            for (ws, wt) in &poses {
                images_s.push(on_s.render(&mut renderer, ws, None)?);
                images_t.push(on_t.render(&mut renderer, wt, None)?);
            }
            let neutral = on_t.render(&mut renderer, &vec![0.0; target.shape_count()], None)?;
            let codes_s = net.encode_rgb(&images_s, Identity::Source)?;
            let codes_t = net.encode_rgb(&images_t, Identity::Target)?;
            let latent = latent_agreement(&codes_s, &codes_t);
            let reenacted = net.translate_rgb(&images_s, Identity::Target)?;
            let (ours, still) = where_it_shows(&images_t, &reenacted, &neutral);
            println!(
                "{} | {name} | {:.3} / {:.3} | {:.4} ({:.4})",
                Path::new(take_path).file_stem().map(|s| s.to_string_lossy()).unwrap_or_default(),
                latent.paired,
                latent.unpaired,
                ours,
                still
            );
        }
    }
    Ok(())
}
