//! The view's server under what pages and other clients may send: garbage on the WebSocket,
//! oversized and malformed messages, requests for what is not there, a page that stops
//! reading — each dropped and counted, the server serving on, memory bounded.

use blendshape::procedural;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};
use tungstenite::Message;
use webview::{Frame, Head, Scene, Take, ViewError, ViewServer};

fn start() -> (ViewServer, usize) {
    let rig = procedural::builtin("ada").unwrap().rig;
    let n = rig.shape_count();
    let scene = Scene { title: "ada".into(), heads: vec![Head::new("source", &rig)], plotted: 0 };
    (ViewServer::start("127.0.0.1:0".parse().unwrap(), scene, None).unwrap(), n)
}

fn frame(index: u64, n: usize) -> Frame {
    Frame {
        index,
        time_s: index as f64 / 60.0,
        weights: vec![vec![0.25; n]],
        angles: None,
        status: String::new(),
    }
}

fn get(at: SocketAddr, path: &str) -> (u16, Vec<u8>) {
    let mut stream = TcpStream::connect(at).unwrap();
    write!(stream, "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).unwrap();
    let text = String::from_utf8_lossy(&response);
    let status = text.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let body = match response.windows(4).position(|w| w == b"\r\n\r\n") {
        Some(at) => response[at + 4..].to_vec(),
        None => Vec::new(),
    };
    (status, body)
}

fn connect(at: SocketAddr) -> tungstenite::WebSocket<TcpStream> {
    let stream = TcpStream::connect(at).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    tungstenite::client(format!("ws://{at}/ws"), stream).unwrap().0
}

/// Waits until `done` holds of the stats (the server counts on its own thread).
fn wait_for(view: &ViewServer, done: impl Fn(&webview::ViewStats) -> bool) -> webview::ViewStats {
    let start = Instant::now();
    loop {
        let stats = view.stats();
        if done(&stats) || start.elapsed() > Duration::from_secs(10) {
            return stats;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Reads messages until a frame with `index` arrives; returns it.
fn read_until(ws: &mut tungstenite::WebSocket<TcpStream>, index: u64) -> serde_json::Value {
    loop {
        if let Message::Text(t) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["index"] == index {
                return v;
            }
        }
    }
}

#[test]
fn the_page_files_and_the_scene_are_served() {
    let (view, n) = start();
    let at = view.address();
    let (status, page) = get(at, "/");
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&page).contains("/view.js"));
    let (status, three) = get(at, "/three.module.min.js");
    assert_eq!(status, 200);
    assert_eq!(three, webview::assets::THREE_MODULE);
    let (status, scene) = get(at, "/scene.json");
    assert_eq!(status, 200);
    let scene: serde_json::Value = serde_json::from_slice(&scene).unwrap();
    assert_eq!(scene["heads"][0]["shapes"].as_array().unwrap().len(), n);
    assert_eq!(scene["live"], true);
    let (status, head) = get(at, "/head/0");
    assert_eq!(status, 200);
    assert_eq!(&head[..4], webview::scene::HEAD_MAGIC);
    for missing in ["/head/1", "/head/-1", "/head/99999999999999999999", "/take.bin", "/nothing"] {
        assert_eq!(get(at, missing).0, 404, "{missing}");
    }
    // /ws without the upgrade is refused, not served.
    assert!((400..500).contains(&get(at, "/ws").0));
}

#[test]
fn garbage_from_pages_is_dropped_and_counted_and_the_stream_goes_on() {
    let (view, n) = start();
    let at = view.address();
    let mut page = connect(at);
    wait_for(&view, |s| s.pages == 1);
    page.send(Message::text("hello")).unwrap();
    page.send(Message::binary(vec![0xff; 100])).unwrap();
    view.publish(&frame(1, n)).unwrap();
    assert_eq!(read_until(&mut page, 1)["weights"][0][0], 0.25);
    let stats = wait_for(&view, |s| s.dropped_total() == 2);
    assert_eq!(stats.dropped.get("text from a page"), Some(&1), "{stats}");
    assert_eq!(stats.dropped.get("binary from a page"), Some(&1), "{stats}");

    // Too large: the page's socket is closed, the server goes on.
    let mut big = connect(at);
    big.send(Message::text("x".repeat(100_000))).unwrap();
    let stats = wait_for(&view, |s| s.dropped.contains_key("message too large"));
    assert_eq!(stats.dropped.get("message too large"), Some(&1), "{stats}");

    // Not a WebSocket frame at all after the handshake (an unmasked frame with a reserved
    // opcode, then noise).
    let mut raw = connect(at);
    raw.get_mut().write_all(&[0x83, 0x7f, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 1, 2, 3]).unwrap();
    let stats = wait_for(&view, |s| s.dropped.contains_key("protocol error"));
    assert_eq!(stats.dropped.get("protocol error"), Some(&1), "{stats}");

    // A client that speaks no HTTP at all.
    let mut junk = TcpStream::connect(at).unwrap();
    junk.write_all(&[0u8; 5000]).unwrap();
    drop(junk);

    // The first page still gets every new frame, and so does a new one.
    let mut late = connect(at);
    wait_for(&view, |s| s.pages >= 2);
    view.publish(&frame(2, n)).unwrap();
    assert_eq!(read_until(&mut page, 2)["index"], 2);
    assert_eq!(read_until(&mut late, 2)["index"], 2);
}

#[test]
fn a_page_that_stops_reading_skips_frames_instead_of_growing_memory() {
    let (view, n) = start();
    let mut page = connect(view.address());
    wait_for(&view, |s| s.pages == 1);
    let frames = 20_000;
    for i in 0..frames {
        view.publish(&frame(i, n)).unwrap();
    }
    // Reading again, the page catches up to the newest frame; what it missed is counted.
    let last = read_until(&mut page, frames - 1);
    assert_eq!(last["index"], frames - 1);
    let stats = wait_for(&view, |s| s.frames_skipped > 0);
    assert!(stats.frames_skipped > 0, "{stats}");
    assert!(stats.frames_sent + stats.frames_skipped <= frames, "{stats}");
    assert_eq!(stats.frames_published, frames);
}

#[test]
fn frames_and_takes_that_do_not_fit_the_scene_are_refused() {
    let (view, n) = start();
    let mut wrong = frame(0, n);
    wrong.weights[0].pop();
    assert!(matches!(view.publish(&wrong), Err(ViewError::WeightCount { .. })));
    let mut two = frame(0, n);
    two.weights.push(vec![0.0; n]);
    assert!(matches!(view.publish(&two), Err(ViewError::HeadCount { expected: 1, got: 2 })));
    let mut nan = frame(0, n);
    nan.weights[0][3] = f32::NAN;
    let error = view.publish(&nan).unwrap_err();
    assert!(matches!(error, ViewError::NotFinite { .. }));
    assert!(error.to_string().contains("is not finite"), "{error}");
    let mut angle = frame(0, n);
    angle.angles = Some([0.0, f32::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert!(matches!(view.publish(&angle), Err(ViewError::NotFinite { .. })));
    assert_eq!(view.stats().frames_published, 0);

    let rig = procedural::builtin("ada").unwrap().rig;
    let scene = Scene { title: "ada".into(), heads: vec![Head::new("source", &rig)], plotted: 0 };
    assert!(matches!(
        Take::new(&scene, 30.0, 10, vec![vec![0.0; n * 9]], None),
        Err(ViewError::WeightCount { .. })
    ));
    assert!(matches!(
        Take::new(&scene, 0.0, 10, vec![vec![0.0; n * 10]], None),
        Err(ViewError::FrameRate(_))
    ));
    assert!(matches!(
        Take::new(&scene, 30.0, 10, vec![vec![0.0; n * 10]], Some(vec![[0.0; 9]; 3])),
        Err(ViewError::AngleCount { expected: 10, got: 3 })
    ));
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let taken = busy.local_addr().unwrap();
    let error = ViewServer::start(taken, scene.clone(), None).err().unwrap();
    assert!(error.to_string().contains(&taken.to_string()), "{error}");
    let nothing = Scene { plotted: 1, ..scene };
    assert!(matches!(
        ViewServer::start("127.0.0.1:0".parse().unwrap(), nothing, None),
        Err(ViewError::Plotted { .. })
    ));
}
