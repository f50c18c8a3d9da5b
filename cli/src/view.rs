//! `faceretarget view`: a report, a character's take or a take file in the browser, through
//! [`webview::ViewServer`]; and the address `live --view` and `view --listen` take.

use crate::args::ViewArgs;
use crate::setup;
use anyhow::{bail, Context, Result};
use blendshape::{Animation, ChannelMap, Rig, WeightPolicy};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use webview::{Head, Scene, Take, ViewServer};

/// `PORT` (this machine only: the page is for the person at it) or `ADDRESS:PORT`.
pub fn view_address(text: &str, flag: &str) -> Result<SocketAddr> {
    if let Ok(port) = text.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    text.parse().with_context(|| format!("{flag} {text}: expected PORT or ADDRESS:PORT"))
}

/// A report's take files, in the order the page shows them: the source, ours, the other
/// methods, the ground truth; variants of a method (`…-without-…`) are left to the report.
fn report_takes(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut methods = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry.with_context(|| format!("reading {}", dir.display()))?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
        let Some(slug) = name.strip_prefix("target-").and_then(|n| n.strip_suffix(".csv")) else { continue };
        if !slug.contains("-without-") {
            methods.push((slug.replace('-', " "), path));
        }
    }
    methods.sort_by_key(|(label, _)| (label != "ours", label.clone()));
    let mut takes = vec![("source".to_string(), dir.join("source.csv"))];
    takes.extend(methods);
    let truth = dir.join("target-ground-truth.json");
    if truth.is_file() {
        takes.push(("ground truth".to_string(), truth));
    }
    Ok(takes)
}

/// `take` on `rig` with its channels exactly the rig's shapes (as a report writes them).
fn exactly_on(take: &Animation, rig: &Rig, path: &Path) -> Result<Vec<f32>> {
    let names: Vec<&str> = rig.shape_names().collect();
    if take.channels().iter().map(String::as_str).ne(names.iter().copied()) {
        bail!(
            "{}: its channels are not the shapes of the rig {} (a report of other rigs? give its --model, or \
             --source and --target)",
            path.display(),
            rig.name()
        );
    }
    Ok(take.values().to_vec())
}

fn report_scene(dir: &Path, args: &ViewArgs) -> Result<(Scene, Take)> {
    let setup = setup::resolve(args.model.as_deref(), args.source.as_ref(), args.target.as_ref(), None)?;
    let Some((_, source)) = &setup.source else {
        bail!("a report is shown on its rigs: give its --model, or --source and --target");
    };
    let target = &setup.target.1;
    let mut heads = Vec::new();
    let mut weights = Vec::new();
    let mut frames = None;
    let mut fps = args.fps;
    for (i, (label, path)) in report_takes(dir)?.into_iter().enumerate() {
        let take = Animation::read(&path, args.fps).with_context(|| format!("reading {}", path.display()))?;
        let rig = if i == 0 { source } else { target };
        if *frames.get_or_insert(take.frame_count()) != take.frame_count() {
            bail!(
                "{}: {} frames, the report's source has {}",
                path.display(),
                take.frame_count(),
                frames.unwrap()
            );
        }
        if i == 0 {
            fps = take.frame_rate();
        }
        weights.push(exactly_on(&take, rig, &path)?);
        heads.push(Head::new(label, rig));
    }
    let plotted = heads.iter().position(|h| h.label == "ours").unwrap_or(0);
    let title = format!("{} · {} → {}", dir.display(), source.name(), target.name());
    let scene = Scene { title, heads, plotted };
    let take = Take::new(&scene, fps, frames.unwrap_or(0), weights, None)?;
    Ok((scene, take))
}

fn take_scene(path: &Path, args: &ViewArgs) -> Result<(Scene, Take)> {
    let label = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut angles = None;
    let (rig, take) = if retarget::is_gltf_path(path) {
        let rig = blendshape::gltf::load_gltf(path, None)?;
        let take = blendshape::gltf::read_morph_animation(path, None)?;
        (rig, take)
    } else {
        let take = Animation::read(path, args.fps).with_context(|| format!("reading {}", path.display()))?;
        // A take that carries the head and eye rotations (Live Link's nine) turns the head.
        angles = take.rotations().and_then(|r| {
            let columns: Option<Vec<usize>> = blendshape::animation::LIVE_LINK_ROTATIONS
                .iter()
                .map(|name| r.channels().iter().position(|c| c.eq_ignore_ascii_case(name)))
                .collect();
            let columns = columns?;
            Some((0..r.frame_count()).map(|f| std::array::from_fn(|i| r.frame(f)[columns[i]])).collect())
        });
        let setup = setup::resolve(args.model.as_deref(), args.source.as_ref(), args.target.as_ref(), None)?;
        // The take is shown on whichever rig its channels name more of.
        let mut rigs = vec![setup.target.1];
        rigs.extend(setup.source.map(|(_, r)| r));
        let matched = |rig: &Rig| {
            let names: Vec<&str> = rig.shape_names().collect();
            ChannelMap::by_name(take.channels(), &names).report.matched.len()
        };
        let best = (0..rigs.len()).max_by_key(|&i| (matched(&rigs[i]), usize::MAX - i)).expect("a rig");
        if matched(&rigs[best]) == 0 {
            bail!("{}: none of its channels names a shape of {}", path.display(), rigs[best].name());
        }
        let rig = rigs.swap_remove(best);
        let names: Vec<&str> = rig.shape_names().collect();
        let map = ChannelMap::by_name(take.channels(), &names);
        let on_rig = take
            .map_to_rig(&map, &rig, (0.0, 1.0), WeightPolicy::Clamp)
            .with_context(|| format!("mapping {} onto {}", path.display(), rig.name()))?;
        (rig, on_rig)
    };
    let title = format!("{label} on {}", rig.name());
    let scene = Scene { title, heads: vec![Head::new(label, &rig)], plotted: 0 };
    let view =
        Take::new(&scene, take.frame_rate(), take.frame_count(), vec![take.values().to_vec()], angles)?;
    Ok((scene, view))
}

pub fn run(args: ViewArgs) -> Result<()> {
    let address = view_address(&args.listen, "--listen")?;
    let (scene, take) = if args.path.is_dir() {
        if !args.path.join("source.csv").is_file() {
            bail!("{}: not an eval report folder (it has no source.csv)", args.path.display());
        }
        report_scene(&args.path, &args)?
    } else {
        take_scene(&args.path, &args)?
    };
    let heads: Vec<String> = scene.heads.iter().map(|h| h.label.clone()).collect();
    let frames = take.frame_count();
    let view = ViewServer::start(address, scene, Some(take))?;
    println!("showing {} ({frames} frames): {}", args.path.display(), heads.join(" | "));
    println!("open {} — Ctrl-C stops", view.url());
    let stop = crate::stop_flag();
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    println!("{}", view.stats());
    Ok(())
}
