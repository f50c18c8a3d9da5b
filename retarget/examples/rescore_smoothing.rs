//! Experiment: other filters over time, or neutral calibration as a plain subtraction, on a
//! suite `eval` already ran, without running the networks again. Each take folder of an `eval
//! --suite` report holds the networks' output before and after neutral calibration
//! (`target-ours-without-neutral-calibration.csv`, `target-ours-without-smoothing.csv`) and the
//! ground truth (`target-ground-truth.json`); this re-filters the calibrated output with each
//! `--smooth` setting given and scores it as the suite does ([`retarget::eval::score`] beside
//! the neutral pose's, [`retarget::suite::take_scores`]). No calibration profile is applied.
//!
//! A setting `subtract:SMOOTH` first replaces the calibration `(w − n) / (1 − n)` by `w − n`
//! (both clamped to [0, 1]). The neutral's reading `n` is recovered per channel from the two
//! files: `n = (w − c) / (1 − c)` at any frame whose calibrated weight `c` is inside (0, 1);
//! a channel with none is at or below `n` on every frame, so both forms give 0 there.
//!
//! `cargo run --release -p retarget --example rescore_smoothing -- TARGET SUITE_DIR SETTING…`
//! (`TARGET` as the CLI takes it; `SETTING` as `eval --smooth`, e.g. `default` or
//! `two-way,beta=5`, optionally after `subtract:`). Prints, per setting, each take's share of
//! the neutral's vertex error removed and its vertex jitter over the truth's, and the mean over
//! the takes.

use blendshape::{Animation, Smoothing};
use retarget::eval::{score, Jitter};
use retarget::method::NEUTRAL;
use retarget::RigSpec;
use std::path::Path;

/// One take of the suite: its name, ground truth, the truth's jitter, the neutral's score and
/// the networks' unsmoothed output.
struct Take {
    name: String,
    truth: Animation,
    truth_jitter: Jitter,
    neutral: retarget::eval::Score,
    unsmoothed: Animation,
    uncalibrated: Animation,
}

/// `unsmoothed` with the subtraction in place of the ratio, from `uncalibrated` (see the top).
fn subtracted(
    uncalibrated: &Animation,
    unsmoothed: &Animation,
) -> Result<Animation, Box<dyn std::error::Error>> {
    let channels = uncalibrated.channels().len();
    let (raw, calibrated) = (uncalibrated.values(), unsmoothed.values());
    if calibrated.len() != raw.len() || unsmoothed.channels() != uncalibrated.channels() {
        return Err("the calibrated and uncalibrated outputs differ in shape".into());
    }
    let mut neutral = vec![None; channels];
    for (i, (&w, &c)) in raw.iter().zip(calibrated).enumerate() {
        if c > 1e-4 && c < 1.0 - 1e-4 && neutral[i % channels].is_none() {
            neutral[i % channels] = Some((w - c) / (1.0 - c));
        }
    }
    let values = raw
        .iter()
        .enumerate()
        .map(|(i, &w)| match neutral[i % channels] {
            Some(n) => (w - n).clamp(0.0, 1.0),
            None => 0.0,
        })
        .collect();
    Ok(uncalibrated.with_values(values)?)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        eprintln!("usage: rescore_smoothing TARGET SUITE_DIR SMOOTH…");
        std::process::exit(2);
    }
    let rig = args[1].parse::<RigSpec>().map_err(retarget::Error::Input)?.load()?;
    let suite = Path::new(&args[2]);
    let settings: Vec<(bool, Smoothing)> = args[3..]
        .iter()
        .map(|s| match s.strip_prefix("subtract:") {
            Some(rest) => rest.parse().map(|f| (true, f)),
            None => s.parse().map(|f| (false, f)),
        })
        .collect::<Result<_, String>>()?;
    let mut folders: Vec<_> = std::fs::read_dir(suite)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("target-ours-without-smoothing.csv").is_file())
        .collect();
    folders.sort();
    if folders.is_empty() {
        return Err(
            format!("{}: no take folders with the networks' unsmoothed output", suite.display()).into()
        );
    }
    let takes = folders
        .iter()
        .map(|folder| -> Result<Take, Box<dyn std::error::Error>> {
            let truth = Animation::read_json(&folder.join("target-ground-truth.json"))?;
            let read = |name: &str| Animation::read_csv(&folder.join(name), truth.frame_rate());
            let unsmoothed = read("target-ours-without-smoothing.csv")?;
            let uncalibrated = read("target-ours-without-neutral-calibration.csv")?;
            let still = vec![0.0; truth.values().len()];
            let neutral = Animation::new(truth.channels().to_vec(), truth.frame_rate(), still)?;
            Ok(Take {
                name: folder.file_name().unwrap_or_default().to_string_lossy().into_owned(),
                truth_jitter: Jitter::of(&rig, &truth)?,
                neutral: score(NEUTRAL, &rig, &neutral, &truth)?,
                truth,
                unsmoothed,
                uncalibrated,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    for (subtract, smoothing) in &settings {
        println!("{}{smoothing}", if *subtract { "subtract:" } else { "" });
        let (mut removed_sum, mut jitter_sum) = (0.0f64, 0.0f64);
        for take in &takes {
            let calibrated = if *subtract {
                subtracted(&take.uncalibrated, &take.unsmoothed)?
            } else {
                take.unsmoothed.clone()
            };
            let ours = score("ours", &rig, &smoothing.apply(&calibrated)?, &take.truth)?;
            let rows = retarget::suite::take_scores(&[take.neutral.clone(), ours], Some(take.truth_jitter))?;
            let ours = &rows[1];
            println!(
                "  {:48} removed {:6.1}%  error {:.5}  jitter {:.2}× truth",
                take.name,
                100.0 * ours.removed,
                ours.mean_vertex_error,
                ours.jitter_vs_truth
            );
            removed_sum += ours.removed as f64;
            jitter_sum += ours.jitter_vs_truth as f64;
        }
        let n = takes.len() as f64;
        println!(
            "  mean over {} takes: removed {:.1}%, jitter {:.2}× truth",
            takes.len(),
            100.0 * removed_sum / n,
            jitter_sum / n
        );
    }
    Ok(())
}
