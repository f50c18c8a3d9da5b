//! Retargeting one frame at a time, causally, for `faceretarget live`: [`LiveRetargeter`] is
//! the [`::live::FrameHandler`] the live loop runs per received frame.
//!
//! A frame goes the way a recorded take goes through [`NetworkRetargeter::run`] — onto the
//! source rig by channel names, rendered, translated, read by BPNet, neutral-calibrated — then
//! through a causal filter ([`Smoothing::stream`], one per subject) and the profile's channel
//! calibrations: the same numbers `retarget --smooth causal…` gives the whole take.
//! Without networks, a frame is matched onto the target by names, as `retarget --target` does.

use crate::error::fail;
use crate::retargeter::NetworkRetargeter;
use crate::{Result, SourceTake};
use ::live::InputFrame;
use blendshape::{Animation, ChannelMap, Profile, Rig, Smoothing, StreamSmoother, WeightPolicy};

/// What turns a source frame into target weights.
enum Chain<'a> {
    /// The networks between two rigs.
    Networks(Box<NetworkRetargeter<'a>>),
    /// The target's shapes by the channels' names.
    ByName(&'a Rig),
}

/// Retargets frames as they arrive, keeping each subject's filter apart.
pub struct LiveRetargeter<'a> {
    chain: Chain<'a>,
    target_channels: Vec<String>,
    profile: Profile,
    smoothing: Smoothing,
    /// One causal filter per subject, made at its first frame.
    smoothers: Vec<StreamSmoother>,
    /// The last channel list seen and its map onto the input rig: a performer's channels stay
    /// the same from frame to frame, and matching names is not free.
    mapped: Option<(Vec<String>, ChannelMap)>,
    /// The last frame's weights on the input rig (by name, clamped), as the chain read them.
    last_input: Vec<f32>,
}

impl<'a> LiveRetargeter<'a> {
    /// Through trained networks (their profile applies; their own smoothing is replaced by
    /// `smoothing`, which must be causal or off).
    pub fn networks(nets: NetworkRetargeter<'a>, smoothing: Smoothing) -> Result<Self> {
        smoothing.stream()?;
        let profile = nets.options().profile.clone();
        let options =
            crate::retargeter::RetargetOptions { smoothing: Smoothing::Off, profile: profile.clone() };
        let nets = nets.with_options(options)?;
        // The neutral calibration renders and runs both networks once: before the first frame.
        nets.neutral_weights()?;
        let target_channels = nets.target.shape_names().map(str::to_string).collect();
        Ok(LiveRetargeter {
            chain: Chain::Networks(Box::new(nets)),
            target_channels,
            profile,
            smoothing,
            smoothers: Vec::new(),
            mapped: None,
            last_input: Vec::new(),
        })
    }

    /// By channel names onto `target`, through `profile`, unfiltered (as `retarget --target`).
    pub fn by_name(target: &'a Rig, profile: Profile) -> Result<Self> {
        profile.check_channels(&target.shape_names().collect::<Vec<_>>())?;
        let target_channels = target.shape_names().map(str::to_string).collect();
        Ok(LiveRetargeter {
            chain: Chain::ByName(target),
            target_channels,
            profile,
            smoothing: Smoothing::Off,
            smoothers: Vec::new(),
            mapped: None,
            last_input: Vec::new(),
        })
    }

    /// The rig incoming channels are matched onto by name (the source rig, or the target).
    pub fn input_rig(&self) -> &Rig {
        match &self.chain {
            Chain::Networks(nets) => nets.source,
            Chain::ByName(target) => target,
        }
    }

    /// The weights on [`LiveRetargeter::input_rig`] of the frame [`LiveRetargeter::retarget`]
    /// last read (its channels by name, clamped to [0, 1]): what the performer did, on that rig.
    pub fn last_input_weights(&self) -> &[f32] {
        &self.last_input
    }

    /// The target's weights for `frame`.
    pub fn retarget(&mut self, frame: &InputFrame) -> Result<Vec<f32>> {
        let rate = (1.0 / frame.period_s) as f32;
        let take = Animation::new(frame.channels.to_vec(), rate, frame.values.clone())?;
        let rig: &'a Rig = match &self.chain {
            Chain::Networks(nets) => nets.source,
            Chain::ByName(target) => target,
        };
        if self.mapped.as_ref().is_none_or(|(channels, _)| channels.as_slice() != frame.channels.as_slice()) {
            let names: Vec<&str> = rig.shape_names().collect();
            let map = ChannelMap::by_name(frame.channels.as_slice(), &names);
            if map.report.matched.is_empty() {
                fail!("none of the frame's channels matches a shape of the rig {}", rig.name());
            }
            self.mapped = Some((frame.channels.to_vec(), map));
        }
        let (_, map) = self.mapped.as_ref().expect("mapped just above");
        let on_rig = take.map_to_rig(map, rig, (0.0, 1.0), WeightPolicy::Clamp)?;
        self.last_input.clear();
        self.last_input.extend_from_slice(on_rig.values());
        let mut weights = match &self.chain {
            Chain::Networks(nets) => {
                let on_source = SourceTake::on_rig_hashed(on_rig, nets.source, nets.source_hash())?;
                nets.run(&on_source)?.unsmoothed.values().to_vec()
            }
            Chain::ByName(_) => on_rig.values().to_vec(),
        };
        while self.smoothers.len() <= frame.subject {
            self.smoothers.push(self.smoothing.stream()?);
        }
        self.smoothers[frame.subject].push(&mut weights, frame.period_s);
        let one = Animation::new(self.target_channels.clone(), rate, weights)?;
        Ok(self.profile.apply(&one)?.values().to_vec())
    }
}

impl ::live::FrameHandler for LiveRetargeter<'_> {
    fn channels(&self) -> &[String] {
        &self.target_channels
    }

    fn frame(&mut self, input: &InputFrame) -> std::result::Result<Vec<f32>, String> {
        self.retarget(input).map_err(|e| e.to_string())
    }
}
