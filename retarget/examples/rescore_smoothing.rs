//! Experiment: other filters over time on a suite `eval` already ran, without running the
//! networks again. Each take folder of an `eval --suite` report holds the networks' output
//! after neutral calibration (`target-ours-without-smoothing.csv`) and the ground truth
//! (`target-ground-truth.json`); this re-filters the first with each `--smooth` setting given
//! and scores it as `eval` does ([`retarget::eval::score`]), beside the neutral pose's error and
//! the truth's jitter from the take's `scores.json`. Reports made with a calibration profile are
//! refused (the profile comes after the filter).
//!
//! `cargo run --release -p retarget --example rescore_smoothing -- TARGET SUITE_DIR SMOOTH…`
//! (`TARGET` as the CLI takes it; `SMOOTH` as `eval --smooth`, e.g. `default` or
//! `two-way,beta=5`). Prints, per setting, each take's share of the neutral's vertex error
//! removed and its vertex jitter over the truth's, and the mean over the takes.

use blendshape::{Animation, Smoothing};
use retarget::RigSpec;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        eprintln!("usage: rescore_smoothing TARGET SUITE_DIR SMOOTH…");
        std::process::exit(2);
    }
    let rig = args[1].parse::<RigSpec>().map_err(retarget::Error::Input)?.load()?;
    let suite = Path::new(&args[2]);
    let settings: Vec<Smoothing> = args[3..].iter().map(|s| s.parse()).collect::<Result<_, String>>()?;
    let mut takes: Vec<_> = std::fs::read_dir(suite)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("target-ours-without-smoothing.csv").is_file())
        .collect();
    takes.sort();
    if takes.is_empty() {
        return Err(
            format!("{}: no take folders with the networks' unsmoothed output", suite.display()).into()
        );
    }
    for smoothing in &settings {
        println!("{smoothing}");
        let (mut removed_sum, mut jitter_sum) = (0.0f64, 0.0f64);
        for take in &takes {
            let scores: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(take.join("scores.json"))?)?;
            let method = |name: &str| {
                scores["scores"]
                    .as_array()
                    .and_then(|rows| rows.iter().find(|r| r["method"] == name))
                    .ok_or_else(|| format!("{}: no `{name}` row in scores.json", take.display()))
            };
            if method(retarget::eval::OURS_WITHOUT_PROFILE).is_ok() {
                return Err(format!("{}: made with a calibration profile", take.display()).into());
            }
            let neutral =
                method(retarget::method::NEUTRAL)?["mean_vertex_error"].as_f64().unwrap_or(f64::NAN);
            let truth_jitter = scores["truth_jitter"]["vertices"].as_f64().unwrap_or(f64::NAN);
            let truth = Animation::read_json(&take.join("target-ground-truth.json"))?;
            let unsmoothed =
                Animation::read_csv(&take.join("target-ours-without-smoothing.csv"), truth.frame_rate())?;
            let filtered = smoothing.apply(&unsmoothed)?;
            let score = retarget::eval::score("ours", &rig, &filtered, &truth)?;
            let removed = 1.0 - score.mean_vertex_error as f64 / neutral;
            let jitter = score.jitter.vertices / truth_jitter;
            println!(
                "  {:48} removed {:6.1}%  error {:.5}  jitter {:.2}× truth",
                take.file_name().unwrap_or_default().to_string_lossy(),
                100.0 * removed,
                score.mean_vertex_error,
                jitter
            );
            removed_sum += removed;
            jitter_sum += jitter;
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
