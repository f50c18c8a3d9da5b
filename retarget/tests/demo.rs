//! The demo and the commands' library paths, end to end on built-in rigs.

use blendshape::{Animation, Manifest};
use retarget::SourceTake;
use retarget::{demo, DemoOptions, RigSpec};

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn demo_writes_every_artefact_and_they_parse() {
    let out = temp_dir("demo");
    let options = DemoOptions { frames: 60, out: out.clone(), networks: None, ..DemoOptions::default() };
    let report = demo(&options).unwrap();
    // The whole take as MP4 too where ffmpeg is installed (CI installs it).
    let mp4 = retarget::ffmpeg_available();
    let exact = |s: &&retarget::Score| s.method == retarget::eval::NAME_MATCHING && s.weight_mae == 0.0;
    let columns =
        2 + report.scores.iter().filter(|s| s.method != retarget::eval::NEUTRAL && !exact(s)).count();
    assert!(columns >= 3, "source, RBF at least, ground truth");
    assert_eq!(report.files.len(), 14 + mp4 as usize, "{:?}", report.files);
    for file in &report.files {
        assert!(file.is_file(), "{} missing", file.display());
        let name = file.file_name().unwrap().to_str().unwrap();
        if file.extension().is_some_and(|e| e == "png") {
            let png = image::open(file).unwrap();
            match name {
                // 6 frames of 96² in 5 rows: source, three methods, ground truth; each row's
                // label in a band to its left.
                "preview.png" => {
                    assert_eq!(png.height(), 5 * 96);
                    assert!((6 * 96 + 40..6 * 96 + 200).contains(&png.width()), "{}", png.width());
                }
                // One row per method.
                "error-maps.png" => {
                    assert_eq!(png.height(), 3 * 96);
                    assert!((6 * 96 + 20..6 * 96 + 200).contains(&png.width()), "{}", png.width());
                }
                "channels.png" => assert!(png.height() > 20 * 10, "{}", png.height()),
                // Four panels of the most active channels over time.
                "over-time.png" => assert!(png.height() > 4 * 100, "{}", png.height()),
                other => panic!("unexpected image {other}"),
            }
            continue;
        }
        if name == "preview.mp4" {
            let probe = std::process::Command::new("ffprobe")
                .args(["-v", "error", "-count_frames", "-show_entries", "stream=nb_read_frames,width"])
                .args(["-of", "csv=p=0"])
                .arg(file)
                .output()
                .unwrap();
            assert_eq!(
                String::from_utf8_lossy(&probe.stdout).trim(),
                format!("{},60", columns * 256),
                "every frame"
            );
            continue;
        }
        if name == "preview.gif" {
            // The whole take: source | each method that moves and is not the truth itself | the
            // ground truth, 256² each, labelled above, the frame and time below (18 pixels each).
            let mut gif = gif::DecodeOptions::new().read_info(std::fs::File::open(file).unwrap()).unwrap();
            assert_eq!((gif.width() as usize, gif.height()), (columns * 256, 18 + 256 + 18));
            let mut frames = 0;
            while gif.read_next_frame().unwrap().is_some() {
                frames += 1;
            }
            assert_eq!(frames, 60, "every frame of a 30 frames/s take");
            continue;
        }
        let text = std::fs::read_to_string(file).unwrap();
        match file.extension().and_then(|e| e.to_str()) {
            Some("csv") => assert_eq!(Animation::parse_csv(&text, file, 30.0).unwrap().frame_count(), 60),
            Some("json") if name == "scores.json" => {
                let json: serde_json::Value = serde_json::from_str(&text).unwrap();
                assert_eq!(json["scores"].as_array().unwrap().len(), 3);
            }
            Some("json") => assert_eq!(Animation::parse_json(&text, file).unwrap().frame_count(), 60),
            Some("obj") => {
                let mesh = blendshape::obj::read_obj(file).unwrap();
                assert!(mesh.face_count() > 1000 && mesh.texcoords.len() == mesh.positions.len());
            }
            Some("md") => assert!(
                text.contains("| name matching |")
                    && text.contains("preview.png")
                    && text.contains("error-maps.png"),
                "{text}"
            ),
            other => panic!("unexpected artefact {other:?}"),
        }
    }
    let by_name = &report.scores[0];
    let rbf = &report.scores[1];
    let neutral = &report.scores[2];
    assert!(
        matches!(rbf.method, retarget::eval::Method::Rbf { .. })
            && rbf.mean_vertex_error < neutral.mean_vertex_error,
        "{:?}",
        report.scores
    );
    assert!(by_name.mean_vertex_error < 0.5 * neutral.mean_vertex_error, "{:?}", report.scores);
    assert!(by_name.render_ssim > neutral.render_ssim && by_name.render_ssim <= 1.0, "{:?}", report.scores);
    // Same seed, same numbers.
    let again = demo(&options).unwrap();
    assert_eq!(again.scores, report.scores);
}

#[test]
fn demo_on_disjoint_names_reports_what_did_not_match() {
    let out = temp_dir("cleo");
    let options =
        DemoOptions { target: "cleo".into(), frames: 30, out, networks: None, ..DemoOptions::default() };
    let report = demo(&options).unwrap();
    // RBF needs no names: it beats name matching where names share nothing.
    assert!(report.scores[1].mean_vertex_error < report.scores[0].mean_vertex_error, "{:?}", report.scores);
    // cleo's MakeHuman-style names share a key with ARKit names only for the jaw.
    let matched: Vec<&str> = report.match_report.matched.iter().map(|m| m.0.as_str()).collect();
    assert_eq!(matched, ["jaw-left", "jaw-right"]);
    assert_eq!(report.match_report.unmatched_target.len(), 29);
}

#[test]
fn eval_without_ground_truth_or_networks_still_previews_and_reports() {
    use retarget::eval::{evaluate, EvalSpec, GroundTruth, TruthChoice};
    let (ada, cleo) = (RigSpec::Builtin("ada".into()), "rigs/none.toml".parse::<RigSpec>().unwrap());
    let (source, target) = (ada.load().unwrap(), blendshape::procedural::builtin("cleo").unwrap().rig);
    // Names cover 2 of cleo's 31 shapes: `auto` finds no ground truth for a manifest pair.
    assert!(GroundTruth::choose(TruthChoice::Auto, &ada, &source, &cleo, &target).unwrap().is_none());
    let space = ada.expression_space(&source).unwrap();
    let take = SourceTake::on_rig(space.sample_animation(20, 30.0, Default::default(), 3).unwrap(), &source)
        .unwrap();
    let out = temp_dir("eval-none");
    let spec = EvalSpec::new("ada → cleo", &source, &target, &take, &space);
    let report = evaluate(&spec).unwrap();
    assert!(report.scores.is_empty() && report.networks.is_none());
    let written = retarget::report::write(&spec, &report, &out, "").unwrap();
    assert!(written.markdown.contains("No ground truth"), "{}", written.markdown);
    assert!(written.files.iter().all(|f| f.is_file()), "{:?}", written.files);
    let preview = image::open(out.join("preview.png")).unwrap();
    assert_eq!(preview.height(), 2 * 96); // source, name matching
    assert!(!out.join("error-maps.png").exists());
    // Written again into the same folder on another take (another busiest frame): only that
    // take's meshes are left.
    let meshes = |dir: &std::path::Path| -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir.join("meshes"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    let first = meshes(&out);
    let other = SourceTake::on_rig(space.sample_animation(16, 30.0, Default::default(), 8).unwrap(), &source)
        .unwrap();
    let spec = EvalSpec::new("ada → cleo", &source, &target, &other, &space);
    let second = retarget::report::write(&spec, &evaluate(&spec).unwrap(), &out, "").unwrap();
    let mut expected: Vec<String> = second
        .files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "obj"))
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    expected.sort();
    assert_ne!(first, expected, "the takes' busiest frames differ");
    assert_eq!(meshes(&out), expected);
    // An animation on the wrong channels makes no take of the rig, with both counts; a take on
    // another rig is refused by the evaluation.
    let wrong = Animation::new(vec!["a".into()], 30.0, vec![0.5]).unwrap();
    let err = SourceTake::on_rig(wrong, &source).unwrap_err();
    assert!(err.chain().contains("1 channels") && err.chain().contains("51 shapes"), "{}", err.chain());
    let (on_cleo, _) = SourceTake::by_name(take.weights(), &target).unwrap();
    let err = evaluate(&EvalSpec::new("x", &source, &target, &on_cleo, &space)).unwrap_err();
    assert_eq!(err.kind(), retarget::ErrorKind::Mismatch, "{err}");
    // A take that moves nothing would score every method as exactly as the neutral: refused.
    let still = take.weights().with_values(vec![0.0; take.weights().values().len()]).unwrap();
    let still = SourceTake::on_rig(still, &source).unwrap();
    let err = evaluate(&EvalSpec::new("x", &source, &target, &still, &space)).unwrap_err();
    assert!(err.to_string().contains("does not move"), "{err}");
}

#[test]
fn rig_specs_and_their_errors() {
    assert_eq!("builtin:ada".parse::<RigSpec>().unwrap(), RigSpec::Builtin("ada".into()));
    assert!("builtin:zed".parse::<RigSpec>().unwrap_err().contains("ada, ben, cleo"));
    let missing: RigSpec = "/nonexistent/rig.toml".parse().unwrap();
    let err = format!("{:#}", missing.load().unwrap_err());
    assert!(err.contains("/nonexistent/rig.toml"), "{err}");
    // A manifest naming a missing mesh points at the mesh.
    let dir = temp_dir("manifest");
    std::fs::create_dir_all(&dir).unwrap();
    let manifest = dir.join("r.toml");
    std::fs::write(&manifest, "[mesh]\nobj = \"missing.obj\"\n").unwrap();
    let err = Manifest::load(&manifest).unwrap_err().to_string();
    assert!(err.contains("missing.obj"), "{err}");
}

#[test]
fn weights_parse_by_name_with_clear_errors() {
    let rig = blendshape::procedural::builtin("ada").unwrap().rig;
    let w = retarget::parse_weights(&rig, "jawOpen=0.7, eyeBlinkLeft=1").unwrap();
    assert_eq!(w[rig.shape_index("jawOpen").unwrap()], 0.7);
    assert_eq!(w.iter().filter(|&&v| v != 0.0).count(), 2);
    assert!(
        format!("{:#}", retarget::parse_weights(&rig, "jawOpn=1").unwrap_err()).contains("no shape `jawOpn`")
    );
    assert!(format!("{:#}", retarget::parse_weights(&rig, "jawOpen").unwrap_err()).contains("name=value"));
    assert!(format!("{:#}", retarget::parse_weights(&rig, "jawOpen=x").unwrap_err()).contains("not a number"));
    assert!(
        format!("{:#}", retarget::parse_weights(&rig, "jawOpen=1.5").unwrap_err()).contains("outside [0, 1]")
    );
}

#[test]
fn retarget_by_name_reports_unknown_channels_and_retargets_the_rest() {
    let ada = blendshape::procedural::builtin("ada").unwrap().rig;
    let ben = blendshape::procedural::builtin("ben").unwrap().rig;
    let csv = "Timecode,BlendShapeCount,EyeBlinkLeft,Bogus,JawOpen\n\
               00:00:00:00.000,3,0.1,5,0.2\n00:00:00:01.000,3,0.9,5,1.4\n";
    let take = Animation::parse_csv(csv, std::path::Path::new("take.csv"), 60.0).unwrap();
    let preview = temp_dir("retarget").with_extension("png");
    let result = retarget::retarget_by_name(&take, Some(&ada), &ben, None, Some(&preview)).unwrap();
    assert_eq!(result.report.unmatched_source, vec!["Bogus"]);
    let jaw = ben.shape_index("jawOpen").unwrap();
    let blink = ben.shape_index("eyeBlink").unwrap();
    // jawOpen 1.4 is clamped; eyeBlink is the mean of the sided sources (only the left exists).
    assert_eq!(result.animation.frame(1)[jaw], 1.0);
    assert_eq!(result.animation.frame(1)[blink], 0.9);
    // Two frames of 96² per row, source and target, each row named in a band to its left: the
    // longer name, "target by name", 14 characters of 8 pixels and two 4-pixel margins.
    let strip = image::open(&preview).unwrap().to_rgb8();
    assert_eq!((strip.width(), strip.height()), (120 + 2 * 96, 2 * 96));
    for row in 0..2 {
        let lettered = (0..120)
            .flat_map(|x| (row * 96..(row + 1) * 96).map(move |y| (x, y)))
            .filter(|&(x, y)| strip.get_pixel(x, y).0[0] > 200)
            .count();
        assert!(lettered > 50, "row {row}'s label: {lettered} pixels");
    }
}

/// A method of the caller's, scored beside the baselines through the `Retargeter` trait.
struct Damped<'a>(retarget::method::NameMatching<'a>, f32);

impl retarget::method::Retargeter for Damped<'_> {
    fn name(&self) -> String {
        format!("name matching × {}", self.1)
    }
    fn retarget(&self, take: &SourceTake) -> retarget::Result<Animation> {
        let full = self.0.retarget(take)?;
        let values = full.values().iter().map(|w| w * self.1).collect();
        Ok(full.with_channels(full.channels().to_vec(), values)?)
    }
}

/// Returns one frame too few.
struct Short<'a>(&'a blendshape::Rig);

impl retarget::method::Retargeter for Short<'_> {
    fn name(&self) -> String {
        "short".into()
    }
    fn retarget(&self, take: &SourceTake) -> retarget::Result<Animation> {
        let names = self.0.shape_names().map(str::to_string).collect();
        Ok(Animation::new(
            names,
            take.weights().frame_rate(),
            vec![0.0; (take.frame_count() - 1) * self.0.shape_count()],
        )?)
    }
}

#[test]
fn any_retargeter_is_scored_beside_the_baselines() {
    use retarget::eval::{evaluate, EvalSpec, GroundTruth, NAME_MATCHING, NEUTRAL};
    use retarget::method::NameMatching;
    let (ada, ben) =
        (blendshape::procedural::builtin("ada").unwrap(), blendshape::procedural::builtin("ben").unwrap());
    let space = ada.expression_space();
    let take = SourceTake::on_rig(space.sample_animation(30, 30.0, Default::default(), 5).unwrap(), &ada.rig)
        .unwrap();
    let truth = GroundTruth::builtin(&ada, &ben);
    let half = Damped(NameMatching::new(&ben.rig), 0.5);
    let spec = EvalSpec {
        truth: Some(&truth),
        rbf_poses: vec![12],
        methods: vec![&half],
        ..EvalSpec::new("ada → ben", &ada.rig, &ben.rig, &take, &space)
    };
    let report = evaluate(&spec).unwrap();
    let rows: Vec<String> = report.scores.iter().map(|s| s.method.label()).collect();
    assert_eq!(
        rows,
        [
            NAME_MATCHING.label(),
            "RBF cross-mapping (k = 12)".into(),
            NEUTRAL.label(),
            "name matching × 0.5".into()
        ]
    );
    assert_eq!(report.scores[3].method, retarget::eval::Method::Other("name matching × 0.5".into()));
    let error = |i: usize| report.scores[i].mean_vertex_error;
    // Halving every weight lands between the full mapping and the neutral on the same frames.
    assert!(error(0) < error(3) && error(3) < error(2), "{:?}", report.scores);
    let wrong = Short(&ben.rig);
    let err = evaluate(&EvalSpec { methods: vec![&wrong], ..spec.clone() }).unwrap_err();
    assert!(matches!(err, retarget::Error::Mismatch(_)) && err.chain().contains("short"), "{}", err.chain());
    // Rows are found by name: a method may not take the name of one of the evaluation's rows,
    // nor two methods one name.
    let ours = Renamed(&half, retarget::OURS.label());
    let err = evaluate(&EvalSpec { methods: vec![&ours], ..spec.clone() }).unwrap_err();
    assert_eq!(err.kind(), retarget::ErrorKind::Settings, "{err}");
    assert!(err.to_string().contains("evaluation's own"), "{err}");
    let err = evaluate(&EvalSpec { methods: vec![&half, &half], ..spec }).unwrap_err();
    assert!(err.to_string().contains("another method"), "{err}");
}

/// A method under another name.
struct Renamed<'a>(&'a dyn retarget::method::Retargeter, String);

impl retarget::method::Retargeter for Renamed<'_> {
    fn name(&self) -> String {
        self.1.clone()
    }
    fn retarget(&self, take: &SourceTake) -> retarget::Result<Animation> {
        self.0.retarget(take)
    }
}

#[test]
fn the_default_demo_reads_motion_images_and_skips_the_shaded_ablation() {
    let out = temp_dir("demo-motion");
    let recipe = retarget::recipe::Recipe::demo().at_test_scale();
    assert!(recipe.reenact.is_none(), "the demo runs fit's chain");
    let options =
        DemoOptions { frames: 24, out: out.clone(), networks: Some(recipe), ..DemoOptions::default() };
    let report = demo(&options).unwrap();
    let ours = report.scores.iter().find(|s| s.method == retarget::OURS).expect("the networks' row");
    assert!(ours.mean_vertex_error.is_finite() && ours.render_ssim.is_finite(), "{ours:?}");
    let figures = report.networks.as_ref().unwrap();
    assert!(figures.ablation.is_empty(), "the loss ablation compares shaded renders");
    assert!(figures.cycle_mae.is_finite(), "{figures:?}");
    for model in ["bpnet-target", "bpnet-target-2", "bpnet-source"] {
        assert!(out.join("models").join(model).join("checkpoint.ckpt").is_file(), "{model}");
    }
    assert!(!out.join("models/reenactnet").exists() && !out.join("models/ablation-l_r").exists());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("motion images, no ReenactNet"), "{md}");
    let _ = std::fs::remove_dir_all(out);
}
