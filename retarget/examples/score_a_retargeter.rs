//! Score a retargeting method of your own beside the built-in ones: implement
//! [`retarget::method::Retargeter`] and pass it to [`retarget::eval::evaluate`], which scores it
//! against the same ground truth as name matching, RBF cross-mapping and the neutral pose.
//!
//! ```sh
//! cargo run --release -p retarget --example score_a_retargeter -- out/score
//! ```
//!
//! The method here is name matching with every weight scaled by a gain: a deliberately simple
//! stand-in for yours. The built-in pair `ada` → `ben` carries an exact ground truth.

use blendshape::Animation;
use retarget::eval::{self, EvalSpec, GroundTruth};
use retarget::method::{NameMatching, Retargeter};
use retarget::SourceTake;
use std::path::Path;

/// Name matching, then every weight times `gain` (clamped to [0, 1]).
struct DampedNames<'a> {
    names: NameMatching<'a>,
    gain: f32,
}

impl Retargeter for DampedNames<'_> {
    fn name(&self) -> String {
        format!("names × {}", self.gain)
    }

    fn retarget(&self, take: &SourceTake) -> retarget::Result<Animation> {
        let matched = self.names.retarget(take)?;
        let damped = matched.values().iter().map(|w| (w * self.gain).clamp(0.0, 1.0)).collect();
        Ok(matched.with_values(damped)?)
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args().nth(1).unwrap_or_else(|| "out/score".into());
    let builtin = |name: &str| blendshape::procedural::builtin(name).ok_or(format!("no built-in rig {name}"));
    let (ada, ben) = (builtin("ada")?, builtin("ben")?);
    let space = ada.expression_space();
    let take = SourceTake::on_rig(space.sample_animation(120, 30.0, Default::default(), 3)?, &ada.rig)?;
    let truth = GroundTruth::builtin(&ada, &ben);
    let ours = DampedNames { names: NameMatching::new(&ben.rig), gain: 0.8 };
    let spec = EvalSpec {
        truth: Some(&truth),
        methods: vec![&ours],
        ..EvalSpec::new("A method of my own on ada → ben", &ada.rig, &ben.rig, &take, &space)
    };
    let evaluation = eval::evaluate(&spec)?;
    for score in &evaluation.scores {
        println!(
            "{:>28}: mean vertex error {:.4}, weight MAE {:.4}",
            score.method, score.mean_vertex_error, score.weight_mae
        );
    }
    retarget::report::write(&spec, &evaluation, Path::new(&out), "")?;
    println!("report: {out}/report.md");
    Ok(())
}
