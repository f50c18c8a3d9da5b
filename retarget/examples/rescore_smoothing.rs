//! Experiment: other filters over time on a suite `eval` already ran, without running the
//! networks again. Each take folder of an `eval --suite` report holds the networks' output
//! after neutral calibration (`target-ours-without-smoothing.csv`) and the ground truth
//! (`target-ground-truth.json`); this re-filters the first with each `--smooth` setting given
//! and scores it as the suite does ([`retarget::eval::score`] beside the neutral pose's,
//! [`retarget::suite::take_scores`]). No calibration profile is applied.
//!
//! `cargo run --release -p retarget --example rescore_smoothing -- TARGET SUITE_DIR SMOOTH…`
//! (`TARGET` as the CLI takes it; `SMOOTH` as `eval --smooth`, e.g. `default` or
//! `two-way,beta=5`). Prints, per setting, each take's share of the neutral's vertex error
//! removed and its vertex jitter over the truth's, and the mean over the takes.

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
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        eprintln!("usage: rescore_smoothing TARGET SUITE_DIR SMOOTH…");
        std::process::exit(2);
    }
    let rig = args[1].parse::<RigSpec>().map_err(retarget::Error::Input)?.load()?;
    let suite = Path::new(&args[2]);
    let settings: Vec<Smoothing> = args[3..].iter().map(|s| s.parse()).collect::<Result<_, String>>()?;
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
            let unsmoothed =
                Animation::read_csv(&folder.join("target-ours-without-smoothing.csv"), truth.frame_rate())?;
            let still = vec![0.0; truth.values().len()];
            let neutral = Animation::new(truth.channels().to_vec(), truth.frame_rate(), still)?;
            Ok(Take {
                name: folder.file_name().unwrap_or_default().to_string_lossy().into_owned(),
                truth_jitter: Jitter::of(&rig, &truth)?,
                neutral: score(NEUTRAL, &rig, &neutral, &truth)?,
                truth,
                unsmoothed,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    for smoothing in &settings {
        println!("{smoothing}");
        let (mut removed_sum, mut jitter_sum) = (0.0f64, 0.0f64);
        for take in &takes {
            let ours = score("ours", &rig, &smoothing.apply(&take.unsmoothed)?, &take.truth)?;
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
