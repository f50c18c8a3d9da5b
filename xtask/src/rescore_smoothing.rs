//! `cargo xtask rescore-smoothing TARGET SUITE_DIR SETTING…`: other filters over time on a suite
//! `eval --suite` already ran, without running the networks again. Each take folder of a suite
//! holds the networks' neutral-calibrated output before the filter
//! (`target-ours-without-smoothing.csv`) and the ground truth (`target-ground-truth.json`); this
//! filters the first with each `--smooth` setting given (`causal,beta=5`, `default`, …) and
//! scores it as the suite does (`retarget::eval::score` beside the neutral's,
//! `retarget::suite::take_scores` and `summarise`, the target's face parts found as `eval` finds
//! them). No calibration profile is applied.
//!
//! Per setting: each take's share of the neutral's vertex error removed, the mean over the
//! suite's parts (the headline) and over the whole mesh, the jitter over the truth's, and the
//! lag — the shift, in frames, at which the filtered weights best match the unfiltered ones
//! (cross-correlation over every channel, mean removed; 0 for a filter with no lag). Prints a
//! Markdown table (also `target/xtask/rescore-smoothing.md`).

use anyhow::{bail, Context, Result};
use blendshape::{Animation, Smoothing};
use retarget::eval::{score, Jitter};
use retarget::method::{Method, NEUTRAL, OURS};
use retarget::suite::{summarise, take_scores, TakeSummary};
use std::path::{Path, PathBuf};

/// The largest lag looked for, frames.
const MAX_LAG: usize = 30;

/// One take of the suite, read once.
struct Take {
    name: String,
    truth: Animation,
    truth_jitter: Jitter,
    neutral: retarget::eval::Score,
    unsmoothed: Animation,
}

/// The shift `s` in `0..=MAX_LAG` maximising the correlation of `filtered[t]` with `input[t − s]`
/// over every channel (each channel's mean removed).
fn lag(filtered: &Animation, input: &Animation) -> usize {
    let (n, k) = (input.frame_count(), input.channels().len());
    let mean = |a: &Animation, c: usize| (0..n).map(|f| a.frame(f)[c] as f64).sum::<f64>() / n.max(1) as f64;
    let means: Vec<(f64, f64)> = (0..k).map(|c| (mean(filtered, c), mean(input, c))).collect();
    let correlation = |s: usize| -> f64 {
        (s..n)
            .map(|t| {
                (0..k)
                    .map(|c| {
                        (filtered.frame(t)[c] as f64 - means[c].0)
                            * (input.frame(t - s)[c] as f64 - means[c].1)
                    })
                    .sum::<f64>()
            })
            .sum::<f64>()
            / (n - s).max(1) as f64
    };
    (0..=MAX_LAG.min(n.saturating_sub(1)))
        .max_by(|&a, &b| correlation(a).total_cmp(&correlation(b)))
        .unwrap_or(0)
}

pub fn rescore_smoothing(root: &Path) -> Result<()> {
    let args: Vec<String> = std::env::args().skip(2).collect();
    if args.len() < 3 {
        bail!("usage: cargo xtask rescore-smoothing TARGET SUITE_DIR SETTING… (SETTING as `eval --smooth`)");
    }
    let rig = args[0].parse::<retarget::RigSpec>().map_err(|e| anyhow::anyhow!(e))?.load()?;
    let parts = retarget::parts::FaceParts::of(&rig)?;
    let suite = PathBuf::from(&args[1]);
    let settings: Vec<Smoothing> = args[2..]
        .iter()
        .map(|s| s.parse().map_err(|e: String| anyhow::anyhow!("{s}: {e}")))
        .collect::<Result<_>>()?;
    let mut folders: Vec<PathBuf> = std::fs::read_dir(&suite)
        .with_context(|| format!("reading {}", suite.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("target-ours-without-smoothing.csv").is_file())
        .collect();
    folders.sort();
    if folders.is_empty() {
        bail!("{}: no take folders with the networks' unsmoothed output", suite.display());
    }
    let takes = folders
        .iter()
        .map(|folder| -> Result<Take> {
            let truth = Animation::read_json(&folder.join("target-ground-truth.json"))?;
            let unsmoothed =
                Animation::read_csv(&folder.join("target-ours-without-smoothing.csv"), truth.frame_rate())?;
            let still = vec![0.0; truth.values().len()];
            let neutral = Animation::new(truth.channels().to_vec(), truth.frame_rate(), still)?;
            Ok(Take {
                name: folder.file_name().unwrap_or_default().to_string_lossy().into_owned(),
                truth_jitter: Jitter::of(&rig, &truth)?,
                neutral: score(&NEUTRAL, &rig, &neutral, &truth, Some(&parts))?,
                truth,
                unsmoothed,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut table = format!(
        "`{}` on {} ({} takes): share of the neutral's error removed, %, mean over parts / whole mesh; \
         jitter over the truth's; lag behind the unfiltered weights, frames (mean over takes)\n\n\
         | setting | mean over parts | whole mesh | {} | jitter | lag |\n|---|---|---|{}---|---|\n",
        args[0],
        suite.display(),
        takes.len(),
        takes.iter().map(|t| format!("`{}`", t.name)).collect::<Vec<_>>().join(" | "),
        "---|".repeat(takes.len()),
    );
    for smoothing in &settings {
        let mut summaries = Vec::new();
        let mut lags = Vec::new();
        for take in &takes {
            let filtered = smoothing.apply(&take.unsmoothed)?;
            let ours = score(&OURS, &rig, &filtered, &take.truth, Some(&parts))?;
            let scores = take_scores(&[take.neutral.clone(), ours], Some(take.truth_jitter), Some(&parts))?;
            summaries.push(TakeSummary {
                name: take.name.clone(),
                origin: String::new(),
                frames: take.truth.frame_count(),
                mean_source_weight: 0.0,
                scores,
            });
            lags.push(lag(&filtered, &take.unsmoothed));
        }
        let overall = summarise(&summaries);
        let ours = overall.iter().find(|m| m.method == Method::Ours).context("ours' row")?;
        let per_take: Vec<String> = summaries
            .iter()
            .map(|t| {
                format!(
                    "{:.1}",
                    100.0 * t.scores.iter().find(|s| s.method == OURS).map_or(f32::NAN, |s| s.removed)
                )
            })
            .collect();
        table.push_str(&format!(
            "| `{smoothing}` | {:.1} | {:.1} | {} | {:.2}× | {:.1} |\n",
            100.0 * ours.mean_removed_over_parts,
            100.0 * ours.mean_removed,
            per_take.join(" | "),
            ours.mean_jitter_vs_truth,
            lags.iter().sum::<usize>() as f64 / lags.len() as f64,
        ));
        eprintln!("{smoothing}: done");
    }
    print!("{table}");
    std::fs::create_dir_all(root.join("target/xtask"))?;
    std::fs::write(root.join("target/xtask/rescore-smoothing.md"), &table)?;
    Ok(())
}
