//! `faceretarget view` serves what a browser shows: a character's GLB take and an eval report,
//! read back over HTTP as the page reads them (the page itself is checked in a real browser
//! by `webview`'s tests).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-view-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn bin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_faceretarget")).args(args).output().unwrap()
}

fn ok(run: Output) -> String {
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    stdout
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A running `view` and the address its page is at (`127.0.0.1:PORT`).
struct Viewing {
    child: Child,
    at: String,
}

// The child is killed and waited for on drop.
#[allow(clippy::zombie_processes)]
fn start_view(args: &[&str]) -> Viewing {
    let mut child = Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .arg("view")
        .args(args)
        .args(["--listen", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    loop {
        let mut line = String::new();
        if stdout.read_line(&mut line).unwrap() == 0 {
            let mut err = String::new();
            child.stderr.as_mut().unwrap().read_to_string(&mut err).unwrap();
            panic!("view ended ({}) before serving: {err}", child.wait().unwrap());
        }
        if let Some(url) = line.trim().strip_prefix("open ") {
            let at =
                url.split_whitespace().next().unwrap().trim_start_matches("http://").trim_end_matches('/');
            return Viewing { child, at: at.to_string() };
        }
    }
}

impl Viewing {
    fn get(&self, path: &str) -> Vec<u8> {
        let mut stream = TcpStream::connect(&self.at).unwrap();
        write!(stream, "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").unwrap();
        let mut response = Vec::new();
        stream.read_to_end(&mut response).unwrap();
        assert!(
            response.starts_with(b"HTTP/1.1 200"),
            "{path}: {}",
            String::from_utf8_lossy(&response[..40])
        );
        let body = response.windows(4).position(|w| w == b"\r\n\r\n").unwrap() + 4;
        response[body..].to_vec()
    }

    fn scene(&self) -> serde_json::Value {
        serde_json::from_slice(&self.get("/scene.json")).unwrap()
    }

    fn take(&self) -> Vec<f32> {
        self.get("/take.bin").chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
    }
}

impl Drop for Viewing {
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status();
        let _ = self.child.wait();
    }
}

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-5, "value {i}: {x} against {y}");
    }
}

#[test]
fn a_characters_glb_take_is_served_frame_for_frame() {
    let dir = temp_dir("glb");
    let (csv, glb) = (dir.join("take.csv"), dir.join("take.glb"));
    ok(bin(&["sample", "--rig", "builtin:ben", "--frames", "30", "--out", s(&csv)]));
    ok(bin(&["export", "--rig", "builtin:ben", "--animation", s(&csv), "--fps", "30", "--out", s(&glb)]));
    let take = blendshape::Animation::read(&csv, 30.0).unwrap();
    let view = start_view(&[s(&glb)]);
    let scene = view.scene();
    assert_eq!(scene["heads"].as_array().unwrap().len(), 1);
    let shapes: Vec<&str> =
        scene["heads"][0]["shapes"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(shapes, take.channels());
    assert_eq!(scene["take"]["frames"], 30);
    assert!((scene["take"]["fps"].as_f64().unwrap() - 30.0).abs() < 1e-3);
    close(&view.take(), take.values());
    // The page and three.js come with it.
    assert!(String::from_utf8_lossy(&view.get("/")).contains("three"));
    assert_eq!(view.get("/three.core.min.js"), webview::assets::THREE_CORE);
}

#[test]
fn an_eval_report_shows_the_source_each_method_and_the_truth() {
    let dir = temp_dir("report");
    let report = dir.join("report");
    ok(bin(&[
        "eval",
        "--source",
        "builtin:ada",
        "--target",
        "builtin:ben",
        "--frames",
        "20",
        "--out",
        s(&report),
    ]));
    let view = start_view(&[s(&report), "--source", "builtin:ada", "--target", "builtin:ben", "--fps", "60"]);
    let scene = view.scene();
    let labels: Vec<&str> =
        scene["heads"].as_array().unwrap().iter().map(|h| h["label"].as_str().unwrap()).collect();
    assert_eq!(
        labels,
        ["source", "name matching", "rbf cross mapping k 22", "rbf cross mapping k 31", "ground truth"]
    );
    let takes: Vec<blendshape::Animation> = [
        "source.csv",
        "target-name-matching.csv",
        "target-rbf-cross-mapping-k-22.csv",
        "target-rbf-cross-mapping-k-31.csv",
        "target-ground-truth.json",
    ]
    .iter()
    .map(|f| blendshape::Animation::read(&report.join(f), 60.0).unwrap())
    .collect();
    let expected: Vec<f32> =
        (0..20).flat_map(|f| takes.iter().flat_map(move |t| t.frame(f).to_vec())).collect();
    close(&view.take(), &expected);
    drop(view);

    // Without its rigs, or with other rigs, a report is refused with the reason.
    let refused = bin(&["view", s(&report), "--listen", "127.0.0.1:0"]);
    assert!(!refused.status.success());
    let swapped = bin(&[
        "view",
        s(&report),
        "--source",
        "builtin:ben",
        "--target",
        "builtin:ada",
        "--listen",
        "127.0.0.1:0",
    ]);
    let message = String::from_utf8_lossy(&swapped.stderr);
    assert!(
        !swapped.status.success() && message.contains("source.csv") && message.contains("not the shapes"),
        "{message}"
    );
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let message = String::from_utf8_lossy(&bin(&["view", s(&empty)]).stderr).into_owned();
    assert!(message.contains("not an eval report folder"), "{message}");
}
