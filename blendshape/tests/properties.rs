//! Property tests of evaluation, its adjoint, cropping and animation I/O on random rigs.

use blendshape::{Animation, Delta, Rig, Shape};
use proptest::prelude::*;
use std::path::Path;

fn coord() -> impl Strategy<Value = f32> {
    -10.0f32..10.0
}

fn point() -> impl Strategy<Value = [f32; 3]> {
    [coord(), coord(), coord()]
}

/// A random rig: `n` vertices, random triangles, shapes stored dense or sparse at random.
fn rig() -> impl Strategy<Value = Rig> {
    (3usize..40, 0usize..9).prop_flat_map(|(n, k)| {
        let neutral = proptest::collection::vec(point(), n);
        let triangles = proptest::collection::vec([0..n as u32, 0..n as u32, 0..n as u32], 1..2 * n);
        let shapes = proptest::collection::vec(
            (proptest::collection::vec((point(), prop::bool::weighted(0.4)), n), any::<bool>()),
            k,
        );
        (neutral, triangles, shapes).prop_map(move |(neutral, triangles, shapes)| {
            let shapes = shapes
                .into_iter()
                .enumerate()
                .map(|(s, (offsets, sparse))| {
                    let dense: Vec<[f32; 3]> =
                        offsets.iter().map(|&(d, moved)| if moved { d } else { [0.0; 3] }).collect();
                    let delta = if sparse { Delta::sparse(&dense) } else { Delta::Dense(dense) };
                    Shape { name: format!("shape{s}"), delta }
                })
                .collect();
            Rig::new("random", neutral, triangles, shapes).unwrap()
        })
    })
}

fn rig_and_weights() -> impl Strategy<Value = (Rig, Vec<f32>, Vec<f32>)> {
    rig().prop_flat_map(|rig| {
        let k = rig.shape_count();
        (Just(rig), proptest::collection::vec(-1.5f32..1.5, k), proptest::collection::vec(-1.5f32..1.5, k))
    })
}

fn close(a: f32, b: f32, scale: f32) -> bool {
    (a - b).abs() <= 1e-5 * scale.max(1.0)
}

proptest! {
    // A fixed seed: CI checks the same cases every run.
    #![proptest_config(ProptestConfig { rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed), ..ProptestConfig::with_cases(200) })]

    #[test]
    fn zero_weights_give_the_neutral(rig in rig()) {
        let v = rig.evaluate(&vec![0.0; rig.shape_count()]).unwrap();
        prop_assert_eq!(v.as_slice(), rig.neutral());
    }

    #[test]
    fn unit_weights_give_each_shape(rig in rig()) {
        let n = rig.vertex_count();
        for k in 0..rig.shape_count() {
            let mut w = vec![0.0; rig.shape_count()];
            w[k] = 1.0;
            let v = rig.evaluate(&w).unwrap();
            let d = rig.shapes()[k].delta.to_dense(n);
            for i in 0..n {
                let b_k = [0, 1, 2].map(|c| rig.neutral()[i][c] + d[i][c]);
                prop_assert_eq!(v[i], b_k);
            }
        }
    }

    #[test]
    fn evaluation_is_affine((rig, w1, w2) in rig_and_weights(), a in -2.0f32..2.0, b in -2.0f32..2.0) {
        let mix: Vec<f32> = w1.iter().zip(&w2).map(|(x, y)| a * x + b * y).collect();
        let (v1, v2, v) = (rig.evaluate(&w1).unwrap(), rig.evaluate(&w2).unwrap(), rig.evaluate(&mix).unwrap());
        for i in 0..rig.vertex_count() {
            for c in 0..3 {
                let b0 = rig.neutral()[i][c];
                let expected = b0 + a * (v1[i][c] - b0) + b * (v2[i][c] - b0);
                prop_assert!(close(v[i][c], expected, 100.0), "{} vs {}", v[i][c], expected);
            }
        }
    }

    #[test]
    fn adjoint_is_the_transpose((rig, w, _) in rig_and_weights(), seed in any::<u64>()) {
        // <J w, g> = <w, Jᵀ g> with J w = V(w) − b0.
        let mut state = seed | 1;
        let mut next = || { state ^= state << 13; state ^= state >> 7; state ^= state << 17; (state % 2001) as f32 / 1000.0 - 1.0 };
        let g: Vec<[f32; 3]> = (0..rig.vertex_count()).map(|_| [next(), next(), next()]).collect();
        let v = rig.evaluate(&w).unwrap();
        let lhs: f64 = v.iter().zip(rig.neutral()).zip(&g)
            .map(|((v, b), g)| (0..3).map(|c| ((v[c] - b[c]) * g[c]) as f64).sum::<f64>()).sum();
        let jt_g = rig.adjoint(&g).unwrap();
        let rhs: f64 = w.iter().zip(&jt_g).map(|(w, d)| (w * d) as f64).sum();
        let scale: f64 = 1.0 + w.iter().zip(&jt_g).map(|(w, d)| (w * d).abs() as f64).sum::<f64>();
        prop_assert!((lhs - rhs).abs() <= 1e-4 * scale, "{lhs} vs {rhs}");
    }

    #[test]
    fn dense_and_sparse_storage_agree((rig, w, _) in rig_and_weights()) {
        let dense = rig.to_dense_storage();
        let (a, b) = (rig.evaluate(&w).unwrap(), dense.evaluate(&w).unwrap());
        for (p, q) in a.iter().zip(&b) {
            for c in 0..3 {
                prop_assert!(close(p[c], q[c], 100.0));
            }
        }
    }

    #[test]
    fn batch_equals_frame_by_frame((rig, w1, w2) in rig_and_weights()) {
        let n = rig.vertex_count();
        let weights: Vec<f32> = w1.iter().chain(&w2).copied().collect();
        let mut batch = vec![[0.0; 3]; if rig.shape_count() == 0 { 0 } else { 2 * n }];
        rig.evaluate_batch_into(&weights, &mut batch).unwrap();
        if rig.shape_count() > 0 {
            prop_assert_eq!(batch[..n].to_vec(), rig.evaluate(&w1).unwrap());
            prop_assert_eq!(batch[n..].to_vec(), rig.evaluate(&w2).unwrap());
            let mut grads = vec![0.0; 2 * rig.shape_count()];
            rig.adjoint_batch_into(&batch, &mut grads).unwrap();
            prop_assert_eq!(grads[..rig.shape_count()].to_vec(), rig.adjoint(&batch[..n]).unwrap());
        }
    }

    #[test]
    fn cropping_commutes_with_evaluation((rig, w, _) in rig_and_weights(), mask_seed in any::<u64>()) {
        let keep: Vec<bool> = (0..rig.vertex_count()).map(|i| (mask_seed >> (i % 64)) & 1 == 1 || i % 3 == 0).collect();
        let Ok(cropped) = rig.crop(&keep) else { return Ok(()) };
        let full = rig.evaluate(&w).unwrap();
        let part = cropped.evaluate(&w).unwrap();
        let source = cropped.source_vertices().unwrap();
        prop_assert_eq!(source.len(), cropped.vertex_count());
        for (p, &s) in part.iter().zip(source) {
            prop_assert!(keep[s as usize]);
            for c in 0..3 {
                prop_assert!(close(p[c], full[s as usize][c], 100.0));
            }
        }
        // Triangles map back to original triangles.
        for t in cropped.triangles() {
            let original = t.map(|v| source[v as usize]);
            prop_assert!(rig.triangles().contains(&original));
        }
    }

    #[test]
    fn csv_round_trip_is_exact(frames in 1usize..20, channels in 1usize..8, seed in any::<u64>()) {
        let mut state = seed | 1;
        let values: Vec<f32> = (0..frames * channels).map(|_| {
            state ^= state << 13; state ^= state >> 7; state ^= state << 17;
            f32::from_bits((state as u32 & 0x3fff_ffff) | 0x3000_0000) * if state & 1 == 0 { 1.0 } else { -1.0 }
        }).collect();
        let names = (0..channels).map(|c| format!("Ch{c}Left")).collect();
        let anim = Animation::new(names, 60.0, values).unwrap();
        let back = Animation::parse_csv(&anim.to_csv(), Path::new("x.csv"), 60.0).unwrap();
        prop_assert_eq!(back.values(), anim.values());
        prop_assert_eq!(back.channels(), anim.channels());
        let again = Animation::parse_csv(&back.to_csv(), Path::new("x.csv"), 60.0).unwrap();
        prop_assert_eq!(again, back);
    }

    /// Any animation — channel names and timecodes with commas, quotes, line breaks, spaces at
    /// either end, any values — written as CSV reads back equal (RFC 4180 quoting).
    #[test]
    fn any_animation_written_as_csv_reads_back_equal(
        names in proptest::collection::hash_set("[a-zA-Z0-9 ,\"\n\r\t_.é-]{1,10}", 1..6),
        frames in proptest::collection::vec((any::<f32>(), "[a-zA-Z0-9 :.,\"\n]{0,12}"), 1..8),
    ) {
        let names: Vec<String> = names.into_iter().collect();
        let k = names.len();
        let rows: Vec<Vec<f32>> = frames
            .iter()
            .enumerate()
            .map(|(f, (v, _))| (0..k).map(|j| if v.is_finite() { v * (j + 1) as f32 } else { f as f32 }).collect())
            .collect();
        let rows: Vec<Vec<f32>> =
            rows.into_iter().map(|r| r.into_iter().map(|v| if v.is_finite() { v } else { 1.0 }).collect()).collect();
        let timecodes: Vec<&str> = frames.iter().map(|(_, t)| t.as_str()).collect();
        let json = serde_json::json!({ "frame_rate": 30.0, "channels": names, "frames": rows, "timecodes": timecodes });
        let anim = Animation::parse_json(&json.to_string(), Path::new("x.json")).unwrap();
        let back = Animation::parse_csv(&anim.to_csv(), Path::new("x.csv"), 30.0);
        prop_assert!(back.is_ok(), "{:?}\n{}", back, anim.to_csv());
        prop_assert_eq!(back.unwrap(), anim);
    }
}

#[test]
fn quoted_csv_fields_and_bad_quotes() {
    let text = "Timecode,BlendShapeCount,\"jaw,Open\",\" eye \"\"x\"\" \"\r\n\"00:01,5\",2,0.5,1\n\n";
    let anim = Animation::parse_csv(text, Path::new("q.csv"), 60.0).unwrap();
    assert_eq!(anim.channels(), ["jaw,Open", " eye \"x\" "]);
    assert_eq!(anim.timecodes().unwrap(), ["00:01,5"]);
    assert_eq!(anim.values(), [0.5, 1.0]);
    for (bad, line) in [("a,b\n\"1\"x,2\n", "2"), ("a,b\n1,\"2\n3,4\n", "2")] {
        let err = Animation::parse_csv(bad, Path::new("q.csv"), 60.0).unwrap_err().to_string();
        assert!(err.contains(&format!("q.csv:{line}")), "{err}");
    }
    assert!(Animation::new(vec![String::new()], 30.0, vec![]).is_err());
}

#[test]
fn bad_weights_and_rigs_are_errors() {
    let rig = Rig::new(
        "r",
        vec![[0.0; 3]; 3],
        vec![[0, 1, 2]],
        vec![Shape { name: "a".into(), delta: Delta::Dense(vec![[1.0; 3]; 3]) }],
    )
    .unwrap();
    assert!(matches!(rig.evaluate(&[f32::NAN]), Err(blendshape::RigError::NonFiniteWeight { .. })));
    assert!(matches!(rig.evaluate(&[0.0, 1.0]), Err(blendshape::RigError::Length { .. })));
    use blendshape::WeightPolicy::*;
    assert_eq!(rig.check_weights(&[1.5], (0.0, 1.0), Clamp).unwrap(), vec![1.0]);
    let err = rig.check_weights(&[1.5], (0.0, 1.0), Reject).unwrap_err();
    assert!(err.to_string().contains("`a`"), "{err}");
    let bad_triangle = Rig::new("r", vec![[0.0; 3]; 3], vec![[0, 1, 3]], vec![]);
    assert!(matches!(bad_triangle, Err(blendshape::RigError::TriangleIndex { index: 3, .. })));
    let nan = Rig::new("r", vec![[f32::NAN, 0.0, 0.0]], vec![], vec![]);
    assert!(matches!(nan, Err(blendshape::RigError::NonFiniteNeutral(0))));
    let dup = Shape { name: "a".into(), delta: Delta::Dense(vec![[0.0; 3]; 3]) };
    let dups = Rig::new("r", vec![[0.0; 3]; 3], vec![], vec![dup.clone(), dup]);
    assert!(matches!(dups, Err(blendshape::RigError::DuplicateShape(_))));
    let unsorted =
        Shape { name: "s".into(), delta: Delta::Sparse { indices: vec![2, 1], offsets: vec![[0.0; 3]; 2] } };
    assert!(Rig::new("r", vec![[0.0; 3]; 3], vec![], vec![unsorted]).is_err());
    assert!(Rig::new("r", vec![], vec![], vec![]).is_err());
    assert!(matches!(rig.crop(&[false, true, true]), Err(blendshape::RigError::EmptyRegion)));
}
