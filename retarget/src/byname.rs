//! The baseline that needs no networks: channels matched by name.

use crate::error::fail;
use crate::method::NameMatching;
use crate::preview::{
    preview_frames, preview_is_animated, render_rig, strip_with_row_labels, write_take_animation,
    PreviewColumn, PREVIEW_FRAMES, PREVIEW_SIZE,
};
use crate::Result;
use blendshape::{Animation, ChannelMap, Rig, WeightPolicy};

/// What [`retarget_by_name`] produced.
#[derive(Debug)]
pub struct Retargeted {
    /// The animation on the target rig's shapes.
    pub animation: Animation,
    /// What matched.
    pub report: blendshape::MatchReport,
    /// Frames retargeted per second (mapping and range checks, not rendering).
    pub frames_per_second: f64,
}

/// Retargets `take` onto `target` by channel names (weights clamped to [0, 1], then through
/// `profile`'s channel calibrations; head and eye rotations passed through); with `preview`, writes a `.png` strip of the most active frames or
/// a `.gif` of the whole take: `source` rig renders (when given) beside `target` renders.
pub fn retarget_by_name(
    take: &Animation,
    source: Option<&Rig>,
    target: &Rig,
    profile: Option<&blendshape::Profile>,
    preview: Option<&std::path::Path>,
) -> Result<Retargeted> {
    if take.frame_count() == 0 {
        fail!("the take has no frames: nothing to retarget");
    }
    let started = std::time::Instant::now();
    let by_name = NameMatching::new(target);
    let report = by_name.map(take.channels()).report;
    if report.matched.is_empty() {
        fail!("{}", crate::take::nothing_matches(target));
    }
    let mut animation = by_name.map_take(take)?;
    if let Some(profile) = profile {
        animation = profile.apply(&animation)?;
    }
    let frames_per_second = take.frame_count() as f64 / started.elapsed().as_secs_f64().max(1e-9);
    if let Some(path) = preview {
        let on_source = source
            .map(|source| {
                let source_names: Vec<&str> = source.shape_names().collect();
                let to_source = ChannelMap::by_name(take.channels(), &source_names);
                take.map_to_rig(&to_source, source, (0.0, 1.0), WeightPolicy::Clamp).map(|a| (source, a))
            })
            .transpose()?;
        let columns: Vec<PreviewColumn> = on_source
            .iter()
            .map(|(rig, a)| PreviewColumn { label: "source", rig, animation: a })
            .chain([PreviewColumn { label: "target by name", rig: target, animation: &animation }])
            .collect();
        if preview_is_animated(path)? {
            write_take_animation(&columns, path)?;
        } else {
            let frames = preview_frames(&animation, PREVIEW_FRAMES);
            let mut rows = Vec::new();
            for c in &columns {
                rows.push(
                    frames
                        .iter()
                        .map(|&f| render_rig(c.rig, c.animation.frame(f), PREVIEW_SIZE))
                        .collect::<Result<_>>()?,
                );
            }
            let labels: Vec<&str> = columns.iter().map(|c| c.label).collect();
            raster::write_png(&strip_with_row_labels(&rows, &labels), path, raster::ColorEncoding::Srgb)?;
        }
    }
    let animation = animation.with_rotations_of(take)?;
    Ok(Retargeted { animation, report, frames_per_second })
}
