//! The page as a viewer sees it: Debian's Chromium, driven by Playwright (npm), opens the view
//! live and on a take; both heads render, nothing logs an error, and the weights the page sets
//! on the target's morph targets are the stream's (live) and the take's (at a seeked frame).

use blendshape::procedural;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use webview::{Frame, Head, Scene, Take, ViewServer};

#[path = "../../blendshape/tests/support/npm.rs"]
mod npm;

/// Playwright's driver (npm), installed under `target/playwright` on first use, and our script
/// copied beside it (ES modules resolve packages from the script's folder).
fn playwright() -> PathBuf {
    let prefix = npm::npm_installed("playwright", &["playwright-core@1.57.0"]);
    let script = prefix.join("page.mjs");
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/page.mjs"), &script).unwrap();
    script
}

fn open(url: &str, mode: &str, frame: usize) -> Value {
    let script = playwright();
    assert!(
        Path::new("/usr/bin/chromium").exists() || std::env::var_os("CHROMIUM").is_some(),
        "the page check needs Chromium (Debian: apt-get install chromium) or CHROMIUM=path"
    );
    let shot = std::env::temp_dir().join(format!("webview-{mode}-{}.png", std::process::id()));
    let run = std::process::Command::new("node")
        .arg(&script)
        .args([url, mode, &frame.to_string()])
        .arg(&shot)
        .output()
        .expect("node did not run");
    let out = String::from_utf8_lossy(&run.stdout);
    let line = out.lines().last().unwrap_or_default();
    serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("{e}: {out}{}", String::from_utf8_lossy(&run.stderr)))
}

fn scene() -> (Scene, usize, usize) {
    let source = procedural::builtin("ada").unwrap().rig;
    let target = procedural::builtin("ben").unwrap().rig;
    let counts = (source.shape_count(), target.shape_count());
    let heads = vec![Head::new("source", &source), Head::new("target", &target)];
    (Scene { title: "ada → ben".into(), heads, plotted: 1 }, counts.0, counts.1)
}

/// Weights that move every shape differently over time, inside [0, 1].
fn weights(count: usize, frame: usize, phase: f32) -> Vec<f32> {
    (0..count).map(|k| 0.5 + 0.5 * ((frame as f32) * 0.07 + k as f32 * 0.9 + phase).sin()).collect()
}

fn check_seen(seen: &Value, labels: &[&str]) {
    assert_eq!(seen["errors"].as_array().unwrap().len(), 0, "the page logged errors: {seen}");
    let got: Vec<&str> = seen["labels"].as_array().unwrap().iter().map(|l| l.as_str().unwrap()).collect();
    assert_eq!(got, labels);
    for (h, share) in seen["pixels"].as_array().unwrap().iter().enumerate() {
        let share = share.as_f64().unwrap();
        assert!(share > 0.03 && share < 0.9, "head {h} covers {share} of its canvas: not a rendered head");
    }
}

fn assert_weights_equal(page: &Value, expected: &[Vec<f32>]) {
    let page = page.as_array().unwrap();
    assert_eq!(page.len(), expected.len());
    for (h, (p, e)) in page.iter().zip(expected).enumerate() {
        let p = p.as_array().unwrap();
        assert_eq!(p.len(), e.len(), "head {h}");
        for (k, (p, e)) in p.iter().zip(e).enumerate() {
            let p = p.as_f64().unwrap();
            assert!((p - *e as f64).abs() < 1e-6, "head {h} channel {k}: page {p}, expected {e}");
        }
    }
}

#[test]
fn the_page_draws_both_heads_with_the_streams_weights() {
    let (scene, ns, nt) = scene();
    let view = ViewServer::start("127.0.0.1:0".parse().unwrap(), scene, None).unwrap();
    let url = view.url();
    let view = Arc::new(view);
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = {
        let (view, stop) = (view.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut f = 0;
            while !stop.load(Ordering::Relaxed) {
                let frame = Frame {
                    index: f as u64,
                    time_s: f as f64 / 60.0,
                    weights: vec![weights(ns, f, 0.0), weights(nt, f, 1.0)],
                    angles: Some([0.1, -0.05, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
                    status: format!("{f} packets in"),
                };
                view.publish(&frame).unwrap();
                f += 1;
                std::thread::sleep(std::time::Duration::from_millis(16));
            }
        })
    };
    let seen = open(&url, "live", 0);
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    check_seen(&seen, &["source", "target"]);
    let frame = seen["frame"].as_u64().unwrap() as usize;
    assert!(frame >= 30);
    assert!(!seen["streamed"].is_null(), "the stream's frame {frame} was not seen by the browser: {seen}");
    let expected = vec![weights(ns, frame, 0.0), weights(nt, frame, 1.0)];
    assert_weights_equal(&seen["influences"], &expected);
    assert_weights_equal(&seen["streamed"], &expected);
    let stats = view.stats();
    assert!(stats.pages_total >= 1 && stats.frames_sent >= 30, "{stats}");
    assert_eq!(stats.dropped_total(), 0, "{stats}");
}

#[test]
fn the_page_plays_a_take_and_seeks_to_a_frame() {
    let (scene, ns, nt) = scene();
    let frames = 90;
    let take_weights = vec![
        (0..frames).flat_map(|f| weights(ns, f, 0.3)).collect(),
        (0..frames).flat_map(|f| weights(nt, f, 2.0)).collect(),
    ];
    let take = Take::new(&scene, 30.0, frames, take_weights, None).unwrap();
    let view = ViewServer::start("127.0.0.1:0".parse().unwrap(), scene, Some(take)).unwrap();
    let seen = open(&view.url(), "take", 57);
    check_seen(&seen, &["source", "target"]);
    assert_eq!(seen["frame"], 57);
    assert_weights_equal(&seen["influences"], &[weights(ns, 57, 0.3), weights(nt, 57, 2.0)]);
}
