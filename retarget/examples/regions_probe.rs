use retarget::regions::{find_regions, pair_regions, write_regions_picture};
fn main() -> retarget::Result<()> {
    let a: retarget::RigSpec = std::env::args().nth(1).unwrap().parse().unwrap();
    let b: retarget::RigSpec = std::env::args().nth(2).unwrap().parse().unwrap();
    let (ra, rb) = (a.load()?, b.load()?);
    let view = retarget::dataset::View::new(64, true);
    let t = std::time::Instant::now();
    let (x, y) = (find_regions(&ra, &view, 3)?, find_regions(&rb, &view, 3)?);
    println!("{:.1} s", t.elapsed().as_secs_f64());
    let p = pair_regions(&x, &y)?;
    for (i, r) in x.iter().enumerate() {
        let names = |rig: &blendshape::Rig, s: &[usize]| {
            s.iter()
                .take(6)
                .map(|&k| rig.shape_names().nth(k).unwrap().to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        println!(
            "{:?} {:?} [{}]  <->  {:?} [{}]",
            r.bounds,
            r.centre,
            names(&ra, &r.shapes),
            y[p[i]].bounds,
            names(&rb, &y[p[i]].shapes)
        );
    }
    write_regions_picture([&ra, &rb], [&x, &y], &p, &view, std::path::Path::new("/tmp/regions.png"))?;
    Ok(())
}
