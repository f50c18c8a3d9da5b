//! Regions of two rigs and their patches (issue #18): prints each region's box and shapes
//! beside its pair on the other rig, writes `OUT/regions.png` (both rigs' regions drawn on
//! their neutral renders) and `OUT/patches.png` (per rig, a few poses: the whole 64² frame,
//! then each region's patch view (its box through a crop camera) at 64²).
//!
//! `cargo run --release -p retarget --example regions_probe -- SOURCE_RIG TARGET_RIG OUT`

use retarget::dataset::View;
use retarget::regions::{find_regions, pair_regions, write_regions_picture};

fn main() -> retarget::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        eprintln!("usage: regions_probe SOURCE_RIG TARGET_RIG OUT");
        std::process::exit(2);
    }
    let spec = |s: &str| -> retarget::Result<blendshape::Rig> {
        let spec: retarget::RigSpec = s.parse().map_err(|e| retarget::Error::Input(format!("{s}: {e}")))?;
        spec.load()
    };
    let (ra, rb) = (spec(&args[1])?, spec(&args[2])?);
    let out = std::path::PathBuf::from(&args[3]);
    std::fs::create_dir_all(&out).map_err(|e| retarget::Error::Output(format!("{}: {e}", out.display())))?;
    let view = View::new(64, true);
    let started = std::time::Instant::now();
    let (x, y) = (find_regions(&ra, &view, 3)?, find_regions(&rb, &view, 3)?);
    println!("regions of both rigs in {:.1} s", started.elapsed().as_secs_f64());
    let pairs = pair_regions(&x, &y)?;
    let names = |rig: &blendshape::Rig, s: &[usize]| {
        s.iter().take(6).filter_map(|&k| rig.shape_names().nth(k)).collect::<Vec<_>>().join(", ")
    };
    for (i, r) in x.iter().enumerate() {
        let side = |b: [f32; 4]| b[2] - b[0];
        println!(
            "{:.2} of the frame [{}]  <->  {:.2} [{}]",
            side(r.bounds),
            names(&ra, &r.shapes),
            side(y[pairs[i]].bounds),
            names(&rb, &y[pairs[i]].shapes)
        );
    }
    write_regions_picture([&ra, &rb], [&x, &y], &pairs, &view, &out.join("regions.png"))?;
    // Patches: rows of poses (neutral, then each region's most active shape at full weight).
    let side = view.size;
    let mut rows = Vec::new();
    for (rig, regions) in [(&ra, &x), (&rb, &y)] {
        let on_rig = view.on(rig);
        let mut renderer = raster::Renderer::new();
        let mut poses = vec![vec![0.0; rig.shape_count()]];
        for r in regions.iter() {
            let mut w = vec![0.0; rig.shape_count()];
            if let Some(&s) = r.shapes.first() {
                w[s] = 1.0;
            }
            poses.push(w);
        }
        for weights in &poses {
            let mut row = vec![on_rig.render(&mut renderer, weights, None)?];
            for r in regions.iter() {
                row.push(r.view(&view, side).on(rig).render(&mut renderer, weights, None)?);
            }
            rows.push(
                row.iter()
                    .map(|bytes| raster::Frame {
                        width: side,
                        height: side,
                        color: bytes
                            .chunks(3)
                            .map(|c| {
                                glam::Vec3::new(
                                    view.encoding.decode(c[0]),
                                    view.encoding.decode(c[1]),
                                    view.encoding.decode(c[2]),
                                )
                            })
                            .collect(),
                        alpha: vec![1.0; side * side],
                    })
                    .collect::<Vec<raster::Frame>>(),
            );
        }
    }
    raster::write_png(&retarget::strip(&rows), &out.join("patches.png"), raster::ColorEncoding::Srgb)?;
    println!("wrote {}/regions.png and patches.png", out.display());
    Ok(())
}
