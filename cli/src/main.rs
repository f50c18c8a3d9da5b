//! `faceretarget`: the command-line front end over the `retarget` library: argument parsing,
//! progress and printing.

use anyhow::{Context, Result};
use blendshape::{Animation, AnimationStyle, ChannelMap, WeightPolicy};
use clap::Parser;
use retarget::recipe::Recipe;
use retarget::train::{Images, RunOptions};
use retarget::{demo, describe, DemoOptions};
use std::path::PathBuf;

mod args;
mod config;
mod live;
mod setup;
mod view;

use args::{Args, Command, Policy, Train};

// Training allocates and frees large tensors every step; glibc's malloc turns that into
// mmap/munmap, page faults and TLB shootdowns (a ReenactNet step at 64² took 292 ms with it,
// 250 ms with mimalloc, same run).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Progress drawn as one terminal bar at a time on stderr (the library reports, we draw).
#[derive(Debug, Default)]
struct TerminalBars(std::sync::Mutex<Option<indicatif::ProgressBar>>);

impl TerminalBars {
    fn sink() -> trainkit::ProgressSink {
        Some(std::sync::Arc::new(Self::default()))
    }
}

impl trainkit::Progress for TerminalBars {
    fn start(&self, title: &str, total: u64, done: u64) {
        let bar = indicatif::ProgressBar::new(total).with_position(done).with_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {prefix} {msg} (eta {eta})",
            )
            .expect("valid progress template"),
        );
        bar.set_prefix(title.to_string());
        if let Some(old) = self.0.lock().expect("progress lock").replace(bar) {
            old.finish_and_clear();
        }
    }
    fn update(&self, done: u64, status: &str) {
        if let Some(bar) = &*self.0.lock().expect("progress lock") {
            bar.set_position(done);
            bar.set_message(status.to_string());
        }
    }
    fn finish(&self) {
        if let Some(bar) = self.0.lock().expect("progress lock").take() {
            bar.finish_and_clear();
        }
    }
}

/// A flag set by Ctrl-C: training writes a checkpoint and stops after the current step.
fn stop_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let set = flag.clone();
    // A second Ctrl-C (or a failure to install the handler) falls back to the default exit.
    let _ = ctrlc::set_handler(move || {
        if set.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nstopping after this step (Ctrl-C again to quit now)");
    });
    flag
}

/// The preset `quality` with its image side replaced by the data's `size`.
fn recipe_for(quality: &str, size: usize, seed: u64) -> Result<Recipe> {
    Ok(Recipe { size, seed, ..Recipe::named(quality)? })
}

/// `recipe` with `--seed` applied when given.
fn with_seed(recipe: Recipe, seed: Option<u64>) -> Recipe {
    Recipe { seed: seed.unwrap_or(recipe.seed), ..recipe }
}

fn train(command: Train) -> Result<()> {
    let run = RunOptions { resume: false, progress: TerminalBars::sink(), stop: Some(stop_flag()) };
    match command {
        Train::Reenact { source, target, align_source, run: train_run } => {
            let (s, t) =
                (retarget::dataset::Dataset::open(&source)?, retarget::dataset::Dataset::open(&target)?);
            let recipe = recipe_for(&train_run.quality, s.manifest.view.size, train_run.seed)?;
            let mut config = autoenc::ReenactTrainConfig { align_source, ..recipe.reenact_config()? };
            config.batch = train_run.batch.unwrap_or(config.batch);
            config.learning_rate = train_run.lr.unwrap_or(config.learning_rate);
            let steps = match (train_run.steps, train_run.epochs) {
                (Some(steps), _) => steps,
                (None, Some(epochs)) => config
                    .steps_for_epochs(epochs, s.manifest.frames, t.manifest.frames)
                    .with_context(|| format!("--epochs {epochs}: more steps than can be counted"))?,
                (None, None) => recipe.reenact.as_ref().map_or(Recipe::REENACT_STEPS, |plan| plan.steps),
            };
            let summary = retarget::train::train_reenact(
                Images::whole(&s),
                Images::whole(&t),
                config,
                steps,
                &train_run.out,
                &RunOptions { resume: train_run.resume, ..run },
            )?;
            report_training("ReenactNet", &summary);
        }
        Train::Bpnet {
            rig,
            dataset,
            patches,
            loss,
            weight_loss,
            test_data,
            lambda_w,
            lambda_r,
            run: train_run,
        } => {
            let rig = rig.load()?;
            let data = retarget::dataset::Dataset::open(&dataset)?;
            let recipe = recipe_for(&train_run.quality, data.manifest.view.size, train_run.seed)?;
            let mut config = recipe.bpnet_config(&rig);
            config.mode = loss.parse()?;
            config.weight_loss = weight_loss.parse()?;
            config.lambda_w = lambda_w;
            config.lambda_r = lambda_r;
            config.batch = train_run.batch.unwrap_or(config.batch);
            config.learning_rate = train_run.lr.unwrap_or(config.learning_rate);
            let steps = match (train_run.steps, train_run.epochs) {
                (Some(steps), _) => steps,
                (None, Some(epochs)) => config
                    .steps_for_epochs(epochs, data.manifest.frames)
                    .with_context(|| format!("--epochs {epochs}: more steps than can be counted"))?,
                (None, None) => recipe.bpnet.steps,
            };
            // Open the test set before training, so a wrong path fails fast.
            let test = test_data.as_deref().map(retarget::dataset::Dataset::open).transpose()?;
            if let Some(test) = &test {
                test.check_rig(&rig)?;
            }
            let run = RunOptions { resume: train_run.resume, ..run };
            let patches = patches.as_deref().map(retarget::dataset::Dataset::open).transpose()?;
            let images = match &patches {
                Some(patches) => Images::with_patch(&data, patches),
                None => Images::whole(&data),
            };
            let summary = retarget::train::train_bpnet(&rig, &[images], config, steps, &train_run.out, &run)?;
            report_training("BPNet", &summary);
            if let Some(test) = &test {
                let report = retarget::train::score_bpnet_held_out(&rig, &data, test, &train_run.out)?;
                println!(
                    "held-out weight MAE on {} images: BPNet {:.4}, mean pose {:.4}, neutral {:.4}; \
                     {} of {} shapes at most 0.8 × the better of the two",
                    report.images,
                    report.mae,
                    report.mean_mae,
                    report.zero_mae,
                    report.shapes_learned(0.8),
                    report.per_shape.len()
                );
            }
        }
    }
    Ok(())
}

fn report_training(name: &str, s: &trainkit::TrainSummary) {
    println!(
        "{name}: steps {}..{}, loss {} → {:.5}, {:.0} images/s; checkpoint {}",
        s.start_step,
        s.steps,
        s.first_losses.as_ref().map(|l| format!("{:.5}", l[0])).unwrap_or_else(|| "-".into()),
        s.last_losses.first().copied().unwrap_or(f64::NAN),
        s.images_per_second,
        s.checkpoint.display()
    );
}

fn main() -> std::process::ExitCode {
    trainkit::retain_freed_memory();
    // Print the error chain ourselves: one line per cause, no backtrace dump.
    let args: Vec<String> = std::env::args().collect();
    let args = match config::expand(args, &<Args as clap::CommandFactory>::command()) {
        Ok(args) => args,
        Err(e) => {
            eprintln!("error: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match run(Args::parse_from(args)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The library says an output exists; the command line says how to replace it.
            let exists = e.chain().any(|c| {
                c.downcast_ref::<retarget::Error>().is_some_and(|r| r.kind() == retarget::ErrorKind::Exists)
            });
            let hint = if exists { " (pass --force to replace it, or write elsewhere)" } else { "" };
            eprintln!("error: {e:#}{hint}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    let force = args.force;
    match args.command {
        Command::Train(command) => train(command)?,
        Command::Recipe { name } => print!("{}", Recipe::named(&name)?.to_toml()?),
        Command::Fit { source, target, quality, recipe, seed, out } => {
            let recipe = match recipe {
                Some(path) => Recipe::read(&path)?,
                None => Recipe::named(&quality)?,
            };
            let recipe = with_seed(recipe, seed);
            let (source_rig, target_rig) = (source.load()?, target.load()?);
            let started = std::time::Instant::now();
            let run = RunOptions { resume: true, progress: TerminalBars::sink(), stop: Some(stop_flag()) };
            let rigs = retarget::Pair {
                source: retarget::fit::FitRig { spec: &source, rig: &source_rig },
                target: retarget::fit::FitRig { spec: &target, rig: &target_rig },
            };
            let bundle = retarget::fit::fit(rigs, &recipe, &out, &run, |stage| {
                println!("[{}/{}] {}", stage.index, stage.count, stage.name)
            })?;
            let patch =
                recipe.patch.map(|p| format!(", the {} read at {}²", p.part, p.side)).unwrap_or_default();
            println!(
                "fitted {} → {} ({} recipe{patch}, seed {}) in {:.0} s: {}\n\
                 retarget a take with: faceretarget retarget --model {} --animation TAKE.csv --out RESULT.csv",
                source_rig.name(),
                target_rig.name(),
                recipe.name,
                recipe.seed,
                started.elapsed().as_secs_f32(),
                bundle.dir.join(retarget::fit::BUNDLE_FILE).display(),
                out.display()
            );
        }
        Command::Demo { source, target, frames, seed, out, quality, no_networks } => {
            // `tiny` is the demo's own recipe at test scale.
            let recipe = match quality.as_str() {
                "tiny" => Recipe { name: "tiny".into(), ..Recipe::demo().at_test_scale() },
                other => Recipe::named(other)?,
            };
            let networks = (!no_networks).then(|| with_seed(recipe, Some(seed)));
            let options = DemoOptions {
                source,
                target,
                frames,
                seed,
                out,
                networks,
                progress: TerminalBars::sink(),
                stop: Some(stop_flag()),
                ..DemoOptions::default()
            };
            let started = std::time::Instant::now();
            let report = demo(&options)?;
            print!("{}", report.text_summary());
            println!(
                "wrote {} files to {} in {:.2} s",
                report.files.len(),
                options.out.display(),
                started.elapsed().as_secs_f32()
            );
        }
        Command::Eval {
            model,
            source: source_spec,
            target: target_spec,
            animation,
            suite,
            fps,
            frames,
            seed,
            truth,
            rbf_poses,
            reenact,
            bpnet,
            source_bpnet,
            ablation,
            test_data,
            no_shadows,
            smooth,
            profile,
            out: destination,
        } => {
            let files: Vec<&std::path::Path> =
                [&animation, &reenact, &bpnet, &source_bpnet, &test_data, &profile]
                    .into_iter()
                    .filter_map(|p| p.as_deref())
                    .chain(suite.iter().chain(&ablation).map(PathBuf::as_path))
                    .collect();
            let rigs: Vec<&retarget::RigSpec> = source_spec.iter().chain(&target_spec).collect();
            let inputs = setup::inputs(&files, &rigs, model.as_deref())?;
            let inputs: Vec<&std::path::Path> = inputs.iter().map(PathBuf::as_path).collect();
            let staged = retarget::StagedFolder::begin(&destination, force, &inputs)?;
            let profile = profile.as_deref().map(blendshape::Profile::read).transpose()?;
            let checkpoints =
                reenact.zip(bpnet).map(|(reenact, target_bpnet)| retarget::retargeter::TrainedModels {
                    reenact: Some(reenact),
                    target_bpnet,
                    source_bpnet,
                    ..Default::default()
                });
            let setup =
                setup::resolve(model.as_deref(), source_spec.as_ref(), target_spec.as_ref(), checkpoints)?;
            let ((source_spec, source), (target_spec, target)) =
                (setup.source.context("--source")?, setup.target);
            let models = setup.models.map(|m| retarget::retargeter::TrainedModels {
                ablation,
                test_data,
                shadows: no_shadows.then_some(false),
                ..m
            });
            let space = source_spec.expression_space(&source)?;
            let truth =
                retarget::eval::GroundTruth::choose(truth, &source_spec, &source, &target_spec, &target)?;
            let started = std::time::Instant::now();
            let files = if !suite.is_empty() {
                let Some(truth) = &truth else {
                    anyhow::bail!("a suite is scored against a ground truth: pass --truth names or builtin")
                };
                let found = retarget::suite::collect_takes(&suite, &source, &space, fps, seed)?;
                for (path, why) in &found.skipped {
                    println!("skipped {}: {why}", path.display());
                }
                println!("ground truth: {}", truth.description);
                let spec = retarget::suite::SuiteSpec {
                    source: &source,
                    target: &target,
                    pose_space: &space,
                    truth,
                    rbf_poses,
                    models: models.as_ref(),
                    seed,
                    smoothing: smooth,
                    profile: profile.as_ref(),
                    out: staged.path(),
                };
                let count = found.takes.len();
                let report = retarget::suite::evaluate_suite(&spec, &found, |i, take| {
                    println!("[{}/{count}] {} ({} frames)", i + 1, take.name, take.take.frame_count());
                })?;
                print!("{}", report.text_table());
                report.files.len()
            } else {
                let take = match &animation {
                    Some(path) => {
                        let mapped = retarget::read_take(path, fps, &source)?;
                        println!("source channels of {}:\n{}", path.display(), mapped.report);
                        mapped.require_match(path, &source)?;
                        mapped.on_rig
                    }
                    None => retarget::SourceTake::on_rig(
                        space.sample_animation(frames, 30.0, AnimationStyle::default(), seed)?,
                        &source,
                    )?,
                };
                let title = format!("Evaluation: `{}` → `{}`", source.name(), target.name());
                let spec = retarget::eval::EvalSpec {
                    truth: truth.as_ref(),
                    rbf_poses,
                    models: models.as_ref(),
                    seed,
                    smoothing: smooth,
                    profile: profile.as_ref(),
                    ..retarget::eval::EvalSpec::new(&title, &source, &target, &take, &space)
                };
                let evaluation = retarget::eval::evaluate(&spec)?;
                print!("{}", retarget::report::text_summary(&evaluation, truth.as_ref()));
                retarget::report::write(&spec, &evaluation, staged.path(), "")?.files.len()
            };
            staged.commit()?;
            println!(
                "wrote {files} files to {} in {:.1} s ({})",
                destination.display(),
                started.elapsed().as_secs_f32(),
                if suite.is_empty() { "report.md" } else { "summary.md" }
            );
        }
        Command::Inspect { rig } => {
            if let Some(path) = rig.path().filter(|_| rig.is_gltf()) {
                print!("{}", retarget::describe_gltf(path)?);
            }
            println!("{}", describe(&rig.load()?));
        }
        Command::Render { rig, weights, animation, frame, fps, size, supersample, no_shadows, out } => {
            let inputs = setup::inputs(&animation.as_deref().into_iter().collect::<Vec<_>>(), &[&rig], None)?;
            retarget::check_output_is_not_an_input(
                &out,
                &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
            )?;
            retarget::check_output_is_new(&out, force)?;
            let rig = rig.load()?;
            let w = match animation {
                Some(path) => {
                    let take = retarget::read_take(&path, fps, &rig)?.on_rig;
                    if frame >= take.frame_count() {
                        anyhow::bail!(
                            "{} has {} frames; --frame {frame} is past the end",
                            path.display(),
                            take.frame_count()
                        );
                    }
                    take.weights().frame(frame).to_vec()
                }
                None => retarget::parse_weights(&rig, &weights)?,
            };
            let settings = raster::RenderSettings {
                shadows: !no_shadows,
                supersample,
                ..raster::RenderSettings::new(size, size)
            };
            raster::write_image(&retarget::render_rig_with(&rig, &w, &settings)?, &out)?;
            println!("wrote {}", out.display());
        }
        Command::Dataset {
            rig: spec,
            frames,
            size,
            seed,
            animation,
            fps,
            poses,
            jitter,
            no_shadows,
            patch,
            out,
        } => {
            if !(jitter.is_finite() && (0.0..=retarget::view::MAX_JITTER_SCALE).contains(&jitter)) {
                anyhow::bail!(
                    "--jitter must be a scale in [0, {}], got {jitter}",
                    retarget::view::MAX_JITTER_SCALE
                );
            }
            let rig = spec.load()?;
            let source = match animation {
                Some(path) => {
                    let mapped = retarget::read_take(&path, fps, &rig)?;
                    print!("{}", mapped.report);
                    mapped.require_match(&path, &rig)?;
                    retarget::dataset::FrameSource::Animation(mapped.on_rig.weights().clone())
                }
                None => retarget::dataset::FrameSource::Mixture(spec.expression_space(&rig)?, poses),
            };
            let jitter = retarget::view::RelativeJitter::default().scaled(jitter);
            let mut view = retarget::view::View::new(size, !no_shadows);
            if let Some(part) = patch {
                let regions = retarget::regions::find_regions(&rig, &view, 3)?;
                view = regions[part.find(&regions)?].view(&view, size);
            }
            let view = view.with_jitter(jitter);
            let options = retarget::dataset::DatasetSpec { frames, seed, view };
            let progress = TerminalBars::sink();
            let bar = trainkit::Reporter::start(&progress, "frames", frames as u64, 0);
            let manifest = retarget::dataset::build(&rig, &source, &options, &out, None, |done, _| {
                bar.update(done as u64, "")
            })?;
            drop(bar);
            println!(
                "{} frames of {} ({}) in {}",
                manifest.frames_done,
                manifest.rig,
                manifest.view,
                out.display()
            );
        }
        Command::Sample { rig: spec, frames, fps, seed, style, out } => {
            let inputs = setup::inputs(&[], &[&spec], None)?;
            retarget::check_output_is_not_an_input(
                &out,
                &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
            )?;
            retarget::check_output_is_new(&out, force)?;
            let rig = spec.load()?;
            let space = spec.expression_space(&rig)?;
            let animation = match style {
                Some(style) => style.sample(&space, frames, fps, seed)?,
                None => space.sample_animation(frames, fps, AnimationStyle::default(), seed)?,
            };
            animation.write(&out)?;
            println!("wrote {} frames of {} channels to {}", frames, rig.shape_count(), out.display());
        }
        Command::Map { animation, rig, fps, policy, out } => {
            let inputs = setup::inputs(&[animation.as_path()], &[&rig], None)?;
            retarget::check_output_is_not_an_input(
                &out,
                &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
            )?;
            retarget::check_output_is_new(&out, force)?;
            let rig = rig.load()?;
            let take = Animation::read(&animation, fps)?;
            let names: Vec<&str> = rig.shape_names().collect();
            let map = ChannelMap::by_name(take.channels(), &names);
            print!("{}", map.report);
            retarget::require_name_match(&map.report, &animation, &rig)?;
            let policy = match policy {
                Policy::Clamp => WeightPolicy::Clamp,
                Policy::Reject => WeightPolicy::Reject,
            };
            let mapped = take
                .map_to_rig(&map, &rig, (0.0, 1.0), policy)
                .with_context(|| format!("mapping {}", animation.display()))?
                .with_rotations_of(&take)?;
            mapped.write(&out)?;
            println!("wrote {} frames to {}", mapped.frame_count(), out.display());
        }
        Command::Retarget {
            model,
            reenact,
            bpnet,
            animation,
            source,
            target,
            fps,
            out,
            preview,
            smooth,
            profile,
        } => {
            let checkpoints =
                reenact.zip(bpnet).map(|(reenact, target_bpnet)| retarget::retargeter::TrainedModels {
                    reenact: Some(reenact),
                    target_bpnet,
                    ..Default::default()
                });
            let setup = setup::resolve(model.as_deref(), source.as_ref(), target.as_ref(), checkpoints)?;
            let mut files = vec![animation.as_path()];
            files.extend(setup.models.iter().flat_map(|m| {
                m.reenact
                    .iter()
                    .chain([&m.target_bpnet])
                    .chain(&m.more_target_bpnets)
                    .chain(&m.target_brow_bpnet)
                    .chain(&m.source_bpnet)
                    .map(PathBuf::as_path)
            }));
            files.extend(profile.as_deref());
            let rigs: Vec<&retarget::RigSpec> =
                setup.source.iter().map(|(spec, _)| spec).chain([&setup.target.0]).collect();
            let inputs = setup::inputs(&files, &rigs, model.as_deref())?;
            let inputs: Vec<&std::path::Path> = inputs.iter().map(PathBuf::as_path).collect();
            for written in [Some(&out), preview.as_ref()].into_iter().flatten() {
                retarget::check_output_is_not_an_input(written, &inputs)?;
                retarget::check_output_is_new(written, force)?;
            }
            // One command, two outputs, one file: the second would replace the first.
            if let Some(preview) = &preview {
                if retarget::check_output_is_not_an_input(preview, &[out.as_path()]).is_err() {
                    anyhow::bail!("--preview {} is --out: write the preview elsewhere", preview.display());
                }
            }
            preview.as_deref().map(retarget::preview_is_animated).transpose()?;
            for written in [Some(&out), preview.as_ref()].into_iter().flatten() {
                retarget::check_output_is_writable(written)?;
            }
            let (target_spec, target) = &setup.target;
            retarget::check_take_output(&out, target_spec, target)?;
            let profile = profile.as_deref().map(blendshape::Profile::read).transpose()?;
            if let Some(p) = &profile {
                p.check_channels(&target.shape_names().collect::<Vec<_>>())?;
            }
            let (output, speed, shown) = match (&setup.models, &setup.source) {
                (Some(models), Some((_, source))) => {
                    let mapped = retarget::read_take(&animation, fps, source)?;
                    print!("{}", mapped.report);
                    let options = retarget::retargeter::RetargetOptions {
                        smoothing: smooth,
                        profile: profile.clone().unwrap_or_default(),
                    };
                    let nets = retarget::retargeter::NetworkRetargeter::from_models(source, target, models)?
                        .with_options(options)?;
                    let result = nets.run(&mapped.on_rig)?;
                    let shown = match &preview {
                        Some(path) => match nets.write_preview(&mapped.on_rig, &result, path)? {
                            Some(frames) => {
                                format!(", preview {} ({frames} frames, source | target)", path.display())
                            }
                            None => {
                                format!(", preview {} (source | the image read | target)", path.display())
                            }
                        },
                        None => String::new(),
                    };
                    if let Some(rotations) = mapped.take.rotations() {
                        println!(
                            "passed through {} head and eye rotation channels",
                            rotations.channels().len()
                        );
                    }
                    let how = format!("through {}, neutral-calibrated, smoothing {smooth}", nets.chain());
                    (mapped.on_rig.with_rotations(&result.animation)?, (result.frames_per_second, how), shown)
                }
                _ => {
                    let take = Animation::read(&animation, fps)?;
                    let source = setup.source.as_ref().map(|(_, rig)| rig);
                    let result = retarget::retarget_by_name(
                        &take,
                        source,
                        target,
                        profile.as_ref(),
                        preview.as_deref(),
                    )
                    .with_context(|| format!("{}", animation.display()))?;
                    print!("{}", result.report);
                    let shown = preview.map(|p| format!(", preview {}", p.display())).unwrap_or_default();
                    (result.animation, (result.frames_per_second, "by channel names".into()), shown)
                }
            };
            let nodes = profile.map(|p| p.nodes).unwrap_or_default();
            retarget::write_take(
                &output,
                &retarget::take_name_of(&animation),
                target_spec,
                target,
                &nodes,
                &out,
            )?;
            println!(
                "wrote {} frames to {} ({:.0} frames/s {}){shown}",
                output.frame_count(),
                out.display(),
                speed.0,
                speed.1
            );
        }
        Command::Live(args) => live::run(args, force)?,
        Command::View(args) => view::run(args)?,
        Command::Export { rig, animation, fps, out, .. } if out.extension().is_some_and(|e| e == "glb") => {
            let inputs = setup::inputs(&animation.as_deref().into_iter().collect::<Vec<_>>(), &[&rig], None)?;
            retarget::check_output_is_not_an_input(
                &out,
                &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
            )?;
            retarget::check_output_is_new(&out, force)?;
            let loaded = rig.load()?;
            let take =
                animation.as_deref().map(|path| retarget::read_take(path, fps, &loaded)).transpose()?;
            let take = take.map(|t| t.on_rig.weights().clone());
            blendshape::gltf::write_glb(&loaded, take.as_ref(), &out)?;
            println!(
                "wrote {} ({} vertices, {} morph targets{})",
                out.display(),
                loaded.vertex_count(),
                loaded.shape_count(),
                take.map(|t| format!(", {} animated frames", t.frame_count())).unwrap_or_default()
            );
        }
        Command::Export { rig, animation, fps, every, out: destination } => {
            let Some(animation) = animation else {
                anyhow::bail!("exporting OBJ frames needs --animation (or --out FILE.glb to write the rig)")
            };
            let inputs = setup::inputs(&[animation.as_path()], &[&rig], None)?;
            let staged = retarget::StagedFolder::begin(
                &destination,
                force,
                &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
            )?;
            let out = staged.path().to_path_buf();
            let rig = rig.load()?;
            let mapped = retarget::read_take(&animation, fps, &rig)?.on_rig;
            let mut written = 0;
            for f in (0..mapped.frame_count()).step_by(every.max(1)) {
                let path = out.join(format!("frame{f:05}.obj"));
                blendshape::obj::write_obj(
                    &path,
                    &rig.evaluate(mapped.weights().frame(f))?,
                    rig.triangles(),
                    rig.uvs(),
                )?;
                written += 1;
            }
            staged.commit()?;
            println!("wrote {written} OBJ files to {}", destination.display());
        }
    }
    Ok(())
}
