//! `faceretarget live` end to end over loopback UDP: the real recording's packets through a
//! fitted retargeter give what `retarget --smooth` with live's filter gives the recorded take; clients
//! nobody here wrote (PyLiveLinkFace, python-osc) talk to it; hostile packets are counted and
//! the stream goes on.

use blendshape::Animation;
use live::packet::{Packet, SHAPES};
use live::vmc::VmcReader;
use live::Recording;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("faceretarget-live-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn bin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_faceretarget")).args(args).output().unwrap()
}

fn ok(run: &Output) -> String {
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    stdout
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn shared(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/livelink").join(file)
}

fn receiver() -> UdpSocket {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    socket
}

/// A running `live`, and the address it listens on (read off its first lines).
struct Live {
    child: Child,
    address: SocketAddr,
    stdout: BufReader<std::process::ChildStdout>,
}

// The child is waited for by `Live::interrupt`, or before the panic when it ends early.
#[allow(clippy::zombie_processes)]
fn start_live(args: &[&str]) -> Live {
    let mut child = Command::new(env!("CARGO_BIN_EXE_faceretarget"))
        .arg("live")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        if stdout.read_line(&mut line).unwrap() == 0 {
            let mut err = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
            let status = child.wait().unwrap();
            panic!("live ended ({status}) before listening:\n{seen}\n{err}");
        }
        seen.push_str(&line);
        if let Some(at) = line.trim().strip_prefix("listening for Live Link Face on ") {
            return Live { address: at.parse().unwrap(), child, stdout };
        }
    }
}

impl Live {
    /// The rest of the first line it prints that starts with `prefix`.
    fn line_after(&mut self, prefix: &str) -> String {
        loop {
            let mut line = String::new();
            assert!(self.stdout.read_line(&mut line).unwrap() > 0, "live never printed {prefix:?}");
            if let Some(rest) = line.trim().strip_prefix(prefix) {
                return rest.split_whitespace().next().unwrap_or_default().to_string();
            }
        }
    }

    /// Ctrl-C, as a user stops it; returns everything it printed after listening.
    fn interrupt(mut self) -> String {
        let status = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status().unwrap();
        assert!(status.success());
        let mut rest = String::new();
        std::io::Read::read_to_string(&mut self.stdout, &mut rest).unwrap();
        let mut err = String::new();
        std::io::Read::read_to_string(self.child.stderr.as_mut().unwrap(), &mut err).unwrap();
        let exit = self.child.wait().unwrap();
        assert!(exit.success(), "live failed after Ctrl-C:\n{rest}\n{err}");
        rest
    }
}

/// How far live (one frame per inference) and `retarget` (frames in batches) may differ: the
/// networks' matrix products round differently at another batch size.
const BATCH_ROUNDING: f32 = 1e-4;

#[test]
fn the_recorded_packets_live_give_the_take_retargeted_causally() {
    let dir = temp_dir("model");
    let model = dir.join("ada-ben");
    ok(&bin(&[
        "fit",
        "--source",
        "builtin:ada",
        "--target",
        "builtin:ben",
        "--quality",
        "tiny",
        "--out",
        s(&model),
    ]));
    let offline = dir.join("causal.csv");
    let dao = shared("dao.csv");
    ok(&bin(&[
        "retarget",
        "--model",
        s(&model),
        "--animation",
        s(&dao),
        "--smooth",
        &blendshape::Smoothing::LIVE.to_string(),
        "--out",
        s(&offline),
    ]));
    let offline = Animation::read(&offline, 60.0).unwrap();

    let (livelink_in, vmc_in) = (receiver(), receiver());
    let record = dir.join("live.csv");
    let mut live = start_live(&[
        "--model",
        s(&model),
        "--listen",
        "127.0.0.1:0",
        "--send-livelink",
        &livelink_in.local_addr().unwrap().to_string(),
        "--subject",
        "ben",
        "--send-vmc",
        &vmc_in.local_addr().unwrap().to_string(),
        "--record",
        s(&record),
        "--view",
        "127.0.0.1:0",
    ]);
    // The browser view's stream, read as a page reads it.
    let view_url = live.line_after("view: open ");
    let ws_url = view_url.replace("http://", "ws://") + "ws";
    let stream =
        std::net::TcpStream::connect(view_url.trim_start_matches("http://").trim_end_matches('/')).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut page = tungstenite::client(ws_url, stream).unwrap().0;
    let recording = Recording::read(&shared("dao.gesichter")).unwrap();
    let send = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut buffer = vec![0u8; 65_536];
    let mut vmc = VmcReader::default();
    let channel =
        |name: &str| offline.channel_index(name).unwrap_or_else(|| panic!("{name} not in the take"));
    let mut compared = 0;
    let mut performer_moved = false;
    // Garbage between the frames: dropped and counted, the stream unharmed.
    let garbage: [&[u8]; 3] = [b"\x06\x00\x00", &[0xff; 320], b""];
    for (f, datagram) in recording.datagrams.iter().enumerate() {
        send.send_to(garbage[f % 3], live.address).unwrap();
        send.send_to(datagram, live.address).unwrap();
        let n = livelink_in.recv(&mut buffer).unwrap();
        let packet = Packet::decode(&buffer[..n]).unwrap();
        assert_eq!(packet.subject, "ben");
        let sent = Packet::decode(datagram).unwrap();
        assert_eq!(packet.time, sent.time, "frame {f}: the capture time passes through");
        assert_eq!(packet.values[52..], sent.values[52..], "frame {f}: the angles pass through");
        let n = vmc_in.recv(&mut buffer).unwrap();
        let frames = vmc.read(&buffer[..n]).unwrap();
        assert_eq!(frames.len(), 1);
        for (name, value) in &frames[0] {
            let want = offline.frame(f)[channel(name)];
            assert!(
                (value - want).abs() <= BATCH_ROUNDING,
                "frame {f} {name}: live {value}, retarget {want}"
            );
            compared += 1;
        }
        // ben's `jawOpen` is ARKit's: it goes out in JawOpen's place.
        let jaw = packet.value("JawOpen").unwrap();
        assert!((jaw - offline.frame(f)[channel("jawOpen")]).abs() <= BATCH_ROUNDING);
        // The view shows the same frame: the performer on the source rig, the character's
        // weights as sent.
        let shown: serde_json::Value = match page.read().unwrap() {
            tungstenite::Message::Text(t) => serde_json::from_str(&t).unwrap(),
            other => panic!("frame {f}: the view sent {other:?}"),
        };
        assert_eq!(shown["index"], f);
        let character = shown["weights"][1].as_array().unwrap();
        assert_eq!(character.len(), offline.channels().len() - 9);
        for (k, value) in character.iter().enumerate() {
            let (value, want) = (value.as_f64().unwrap(), offline.frame(f)[k] as f64);
            assert!(
                (value - want).abs() <= BATCH_ROUNDING as f64,
                "frame {f} channel {k}: view {value}, retarget {want}"
            );
        }
        let angles: Vec<f32> =
            shown["angles"].as_array().unwrap().iter().map(|a| a.as_f64().unwrap() as f32).collect();
        assert_eq!(angles, sent.values[52..]);
        performer_moved |= shown["weights"][0].as_array().unwrap().iter().any(|w| w.as_f64().unwrap() > 0.05);
    }
    assert!(performer_moved, "the view's performer never moved");
    assert_eq!(compared, 180 * (offline.channels().len() - 9));
    let printed = live.interrupt();
    assert!(printed.contains("180 frames out"), "{printed}");
    assert!(printed.contains("truncated") && printed.contains("wrong version"), "{printed}");
    assert!(
        printed.contains("view: 0 pages, 180 frames sent")
            || printed.contains("view: 1 page, 180 frames sent"),
        "{printed}"
    );
    let recorded = Animation::read(&record, 60.0).unwrap();
    assert_eq!(recorded.channels(), offline.channels());
    assert_eq!(recorded.frame_count(), 180);
    for (a, b) in recorded.values().iter().zip(offline.values()) {
        assert!((a - b).abs() <= BATCH_ROUNDING, "recorded {a}, retarget {b}");
    }
    // Some weight moved: the comparison is not of two neutral takes.
    assert!(recorded.values().iter().any(|v| *v > 0.05));

    // The two-way default cannot run live, and says what can.
    let refused = bin(&["live", "--model", s(&model), "--listen", "127.0.0.1:0", "--smooth", "default"]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("cannot run live"));
    // A record the run could not write is refused before it starts, not after it ends.
    let vrma = dir.join("live.vrma");
    let refused = bin(&["live", "--model", s(&model), "--listen", "127.0.0.1:0", "--record", s(&vrma)]);
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("not a VRM avatar"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    assert!(!vrma.exists());
}

/// A Python with PyLiveLinkFace and python-osc under `target/` (installed on first use).
fn python_clients() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let venv = root.join("target/py-clients");
    let python = venv.join("bin/python");
    if !python.exists() {
        let made =
            Command::new("python3").args(["-m", "venv"]).arg(&venv).status().expect("python3 is needed");
        assert!(made.success(), "python3 -m venv failed");
        let pip = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", "PyLiveLinkFace==0.1", "python-osc==1.10.2"])
            .status()
            .unwrap();
        assert!(pip.success(), "pip install PyLiveLinkFace python-osc failed");
    }
    python
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn pylivelinkface_and_python_osc_talk_to_live() {
    let python = python_clients();
    let dir = temp_dir("clients");
    let record = dir.join("python.csv");
    let (livelink_port, vmc_port) = (free_port(), free_port());
    let live = start_live(&[
        "--target",
        "builtin:ada",
        "--listen",
        "127.0.0.1:0",
        "--send-livelink",
        &format!("127.0.0.1:{livelink_port}"),
        "--send-vmc",
        &format!("127.0.0.1:{vmc_port}"),
        "--record",
        s(&record),
    ]);
    let frames = 30;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/live_clients.py");
    let clients = Command::new(&python)
        .arg(&script)
        .args([live.address.port(), livelink_port, vmc_port, frames].map(|p| p.to_string()))
        .output()
        .unwrap();
    let printed = live.interrupt();
    assert!(clients.status.success(), "{}", String::from_utf8_lossy(&clients.stderr));
    let received: serde_json::Value = serde_json::from_slice(&clients.stdout).unwrap();
    let received = received.as_array().unwrap();
    assert_eq!(received.len(), frames as usize, "{printed}");
    let recorded = Animation::read(&record, 60.0).unwrap();
    assert_eq!(recorded.frame_count(), frames as usize);
    let ada: Vec<String> = recorded.channels()[..recorded.channels().len() - 9].to_vec();
    let mut compared = 0;
    for (f, frame) in received.iter().enumerate() {
        let livelink = &frame["livelink"];
        // Sent back under the performer's subject name, at its rate.
        assert_eq!(livelink["name"], "python");
        assert_eq!(livelink["fps"], 60);
        let back: Vec<f32> =
            livelink["values"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        let sent: Vec<f32> =
            frame["sent"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        // By name onto ada (ARKit shapes) and back: what PyLiveLinkFace decodes is what it sent,
        // shape by shape in packet order (ada has every ARKit shape but TongueOut), and the
        // head yaw passes through.
        for (i, shape) in SHAPES.iter().enumerate() {
            if *shape != "TongueOut" {
                assert!(
                    (back[i] - sent[i]).abs() < 1e-6,
                    "frame {f} {shape}: sent {}, back {}",
                    sent[i],
                    back[i]
                );
                compared += 1;
            }
        }
        assert!((back[52] - sent[52]).abs() < 1e-6);
        // python-osc sees one value per ada shape, with the recorded weight, then Apply.
        let vmc = frame["vmc"].as_array().unwrap();
        let values: Vec<(&str, f32)> = vmc
            .iter()
            .filter(|m| m[0] == "/VMC/Ext/Blend/Val")
            .map(|m| (m[1][0].as_str().unwrap(), m[1][1].as_f64().unwrap() as f32))
            .collect();
        assert_eq!(values.iter().map(|(n, _)| n.to_string()).collect::<Vec<_>>(), ada);
        for (c, (_, v)) in values.iter().enumerate() {
            assert!((v - recorded.frame(f)[c]).abs() < 1e-6);
        }
        assert!(vmc.iter().any(|m| m[0] == "/VMC/Ext/Bone/Pos"
            && m[1][0] == "Head"
            && m[1].as_array().unwrap().len() == 8));
        assert_eq!(vmc.last().unwrap()[0], "/VMC/Ext/Blend/Apply");
    }
    assert_eq!(compared, frames as usize * 51);
    let jaw = recorded.channel_index("jawOpen").unwrap();
    assert!((recorded.frame(frames as usize - 1)[jaw] - 0.8).abs() < 1e-6);
}
