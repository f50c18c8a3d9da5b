//! Retarget a recorded take with a fitted bundle (from `faceretarget fit` or the `fit_a_pair`
//! example): read the take onto the source rig by channel name, run the networks, keep the
//! head and eye rotations, and write the target's animation.
//!
//! ```sh
//! cargo run --release -p retarget --example retarget_a_take -- out/ada-on-ben take.csv out/on-ben.csv
//! ```

use retarget::fit::{Bundle, Role};
use retarget::retargeter::RetargetOptions;
use retarget::Pair;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [bundle, take, out] = args.as_slice() else {
        return Err("usage: retarget_a_take BUNDLE TAKE.csv|.json OUT.csv|.json".into());
    };
    let bundle = Bundle::open(Path::new(bundle))?;
    // The rigs the bundle recorded, checked to be the ones it was fitted for.
    let ((_, source), (target_spec, target)) =
        (bundle.rig(Role::Source, None)?, bundle.rig(Role::Target, None)?);
    let nets = bundle.retargeter(Pair { source: &source, target: &target }, RetargetOptions::default())?;
    // Live Link CSVs carry no frame rate: 60 frames/s is the iPhone's.
    let mapped = retarget::read_take(Path::new(take), 60.0, &source)?;
    mapped.require_match(Path::new(take), &source)?;
    print!("{}", mapped.report);
    let result = nets.run(&mapped.on_rig)?;
    let animation = mapped.on_rig.with_rotations(&result.animation)?;
    let name = retarget::take_name_of(Path::new(take));
    retarget::write_take(&animation, &name, &target_spec, &target, &Default::default(), Path::new(out))?;
    println!(
        "{} frames onto {} at {:.0} frames/s: {out}",
        animation.frame_count(),
        target.name(),
        result.frames_per_second
    );
    Ok(())
}
