//! Unsupervised facial blendshape retargeting as a library: take an animation made for one rig
//! and play it on another, through rendered images and two trained networks, with no hand-made
//! correspondences. The `faceretarget` binary is a thin front end over this crate.
//!
//! The main types:
//! - [`RigSpec`]: `builtin:NAME`, a rig manifest, or a glTF file, loaded into a
//!   [`blendshape::Rig`]; [`Pair`]: a source and a target of anything.
//! - [`recipe::Recipe`]: one training plan as a value (view, poses, networks, losses, patch,
//!   seed), and [`recipe::Recipe::train`], the one training run; [`fit::fit`] runs it for a
//!   pair and writes the [`fit::Bundle`], opened again with the check that it is used with the
//!   rigs it was fitted for.
//! - [`SourceTake`]: a take on a rig's shapes in the rig's order, with its head and eye
//!   rotations ([`read_take`] reads one from a recording).
//! - [`method::Retargeter`]: a take on the source rig in, the same frames on the target out —
//!   [`method::NameMatching`], [`method::RbfCrossMapping`], [`method::Neutral`] and
//!   [`retargeter::NetworkRetargeter`] (source renders → ReenactNet → BPNet → neutral
//!   calibration → the mouth and brow fits, [`refine::PartFit`] → smoothing → the profile's channels;
//!   the cycle back).
//! - [`registration::register_by_shapes`]: the source's motion images registered onto the
//!   target's layout by the rigs' shapes (the recipe's `registration = "shapes"`; by default the
//!   datasets' activity, `autoenc::align::register`).
//! - [`view::View`]: how every image for the networks is made (size, framing, shadows,
//!   supersampling, encoding, jitter), recorded with datasets and checkpoints; [`dataset`]:
//!   rendered training datasets (building, resuming, reading); [`train`]: the networks trained
//!   on them; [`render_loss::RasterRenderingLoss`]: BPNet's rendering loss through the
//!   differentiable rasterizer.
//! - [`eval::evaluate`] → [`eval::Evaluation`], a plain value (ground truth, every method's
//!   scores, cycle consistency, the BPNet ablation and bound), [`report::write`] its folder of
//!   Markdown, figures and animations; [`suite`]: the same over a suite of takes.
//! - [`stream::LiveRetargeter`]: one frame at a time, causally, for the live loop of the
//!   [`live`] crate.
//! - [`read_take`], [`retarget_by_name`] (with previews); [`demo()`]: the end-to-end job on
//!   built-in rigs.
//! - [`Error`]: every failure, by kind ([`Error::Mismatch`] for networks used with the wrong
//!   rigs or view, [`Error::Input`] for a file that is not what it should be, …).
//!
//! Retargeting a built-in pair at test scale (seconds; [`recipe::Recipe::recommended`] is the
//! real one):
//!
//! ```
//! use retarget::fit::{fit, FitRig};
//! use retarget::recipe::Recipe;
//! use retarget::retargeter::NetworkRetargeter;
//! use retarget::train::RunOptions;
//! use retarget::{Pair, RigSpec};
//!
//! # fn main() -> retarget::Result<()> {
//! let (ada, ben): (RigSpec, RigSpec) = ("builtin:ada".parse().unwrap(), "builtin:ben".parse().unwrap());
//! let (source, target) = (ada.load()?, ben.load()?);
//! let dir = std::env::temp_dir().join(format!("retarget-doc-{}", std::process::id()));
//! let rigs = Pair { source: FitRig { spec: &ada, rig: &source }, target: FitRig { spec: &ben, rig: &target } };
//! let bundle = fit(rigs, &Recipe::tiny(), &dir, &RunOptions::default(), |_| {})?;
//! let nets = NetworkRetargeter::from_models(&source, &target, &bundle.models())?;
//! let sampled = ada.expression_space(&source)?.sample_animation(8, 30.0, Default::default(), 3)?;
//! let take = retarget::SourceTake::on_rig(sampled, &source)?;
//! let on_target = nets.run(&take)?.animation;
//! assert_eq!((on_target.frame_count(), on_target.channels().len()), (8, target.shape_count()));
//! # std::fs::remove_dir_all(dir).ok();
//! # Ok(())
//! # }
//! ```

mod byname;
pub mod dataset;
mod demo;
mod error;
pub mod eval;
pub mod fit;
pub mod method;
mod output;
pub mod parts;
mod preview;
pub mod recipe;
pub mod refine;
pub mod regions;
pub mod registration;
pub mod render_loss;
pub mod report;
pub mod retargeter;
mod rigs;
pub mod stream;
pub mod suite;
mod take;
pub mod train;
pub mod view;

pub use byname::{retarget_by_name, Retargeted};
pub use demo::{demo, DemoOptions, DemoReport, NetworkFigures};
pub use error::{Error, ErrorKind, Result, ResultExt};
pub use eval::{Score, OURS};
pub use output::{
    check_output_is_new, check_output_is_not_an_input, check_output_is_writable, check_take_output,
    take_name_of, write_take, StagedFolder,
};
pub use preview::{
    ffmpeg_available, preview_frames, preview_is_animated, render_rig, render_rig_with, strip,
    strip_with_row_labels, with_column_labels, write_take_animation, write_take_animations, PreviewColumn,
    ANIMATED_PREVIEW_SIZE,
};
pub use rigs::{describe, describe_gltf, is_gltf_path, parse_weights, RigSpec};
pub use take::{read_take, require_name_match, MappedTake, SourceTake};

/// One value for each side of a retargeting: the source (where takes come from) and the target
/// (what they are played on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pair<T> {
    /// The source's.
    pub source: T,
    /// The target's.
    pub target: T,
}

impl<T> Pair<T> {
    /// Both sides through `f`, source first.
    pub fn map<U>(self, mut f: impl FnMut(T) -> U) -> Pair<U> {
        Pair { source: f(self.source), target: f(self.target) }
    }

    /// Both sides by reference.
    pub fn as_ref(&self) -> Pair<&T> {
        Pair { source: &self.source, target: &self.target }
    }
}
