//! The live loop over loopback UDP: frames in, handled, out as Live Link Face and VMC; hostile
//! datagrams dropped and counted by reason; subjects kept apart; a flood leaves one frame per
//! subject pending.

use live::packet::{device_id_for, FrameTime, Packet, SHAPES, VALUE_COUNT};
use live::vmc::VmcReader;
use live::{FrameHandler, InputFrame, Server, ServerOptions, Stats};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Doubles every weight and remembers which subject each frame was of.
struct Doubler {
    channels: Vec<String>,
    seen: Arc<Mutex<Vec<(usize, f32)>>>,
}

impl FrameHandler for Doubler {
    fn channels(&self) -> &[String] {
        &self.channels
    }

    fn frame(&mut self, input: &InputFrame) -> Result<Vec<f32>, String> {
        self.seen.lock().unwrap().push((input.subject, input.values[17]));
        if input.values[0] > 0.99 {
            return Err("refused".into());
        }
        Ok(input.values.iter().map(|v| 2.0 * v).collect())
    }
}

fn packet(subject: &str, frame: i32, jaw: f32) -> Packet {
    let mut values = [0.0; VALUE_COUNT];
    values[17] = jaw;
    values[52] = 0.1; // HeadYaw
    Packet {
        device_id: device_id_for(subject),
        subject: subject.into(),
        time: FrameTime { frame, sub_frame: 0.0, rate_numerator: 60, rate_denominator: 1 },
        values,
    }
}

struct Running {
    address: SocketAddr,
    vmc_address: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<live::Served>,
    seen: Arc<Mutex<Vec<(usize, f32)>>>,
}

fn start(livelink_out: SocketAddr, vmc_out: SocketAddr) -> Running {
    let loopback: SocketAddr = "127.0.0.1:0".parse().unwrap();
    // The target's channels: a jaw and a blink, named as a character would name them.
    let channels: Vec<String> = SHAPES.iter().map(|s| format!("char_{s}")).collect();
    let mut livelink_channels = vec![Vec::new(); SHAPES.len()];
    livelink_channels[17] = vec![(17, 1.0)];
    let server = Server::bind(ServerOptions {
        listen_livelink: Some(loopback),
        listen_vmc: Some(loopback),
        send_livelink: Some(livelink_out),
        send_vmc: Some(vmc_out),
        subject: None,
        livelink_channels,
        record: true,
    })
    .unwrap();
    let (address, vmc_address) = (server.livelink_address().unwrap(), server.vmc_address().unwrap());
    let stop = Arc::new(AtomicBool::new(false));
    let seen = Arc::new(Mutex::new(Vec::new()));
    let mut handler = Doubler { channels, seen: seen.clone() };
    let stop_run = stop.clone();
    let thread = std::thread::spawn(move || server.run(&mut handler, stop_run, &mut |_: &Stats| {}));
    Running { address, vmc_address, stop, thread, seen }
}

fn receiver() -> UdpSocket {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    socket
}

#[test]
fn frames_go_through_and_hostile_datagrams_are_counted() {
    let (livelink_in, vmc_in) = (receiver(), receiver());
    let run = start(livelink_in.local_addr().unwrap(), vmc_in.local_addr().unwrap());
    let send = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut buffer = vec![0u8; 65_536];

    // Frames in lockstep: each answered before the next is sent, in both protocols.
    let mut vmc = VmcReader::default();
    for f in 0..5 {
        send.send_to(&packet("iPhone", f, 0.1 * f as f32).encode(), run.address).unwrap();
        let n = livelink_in.recv(&mut buffer).unwrap();
        let out = Packet::decode(&buffer[..n]).unwrap();
        assert_eq!(out.time.frame, f);
        assert_eq!(out.subject, "iPhone");
        assert!((out.values[17] - 0.2 * f as f32).abs() < 1e-6, "{}", out.values[17]);
        assert_eq!(out.values[0], 0.0, "a shape the map does not name is sent as 0");
        assert_eq!(out.values[52], 0.1, "angles pass through");
        let n = vmc_in.recv(&mut buffer).unwrap();
        let frames = vmc.read(&buffer[..n]).unwrap();
        assert_eq!(frames.len(), 1);
        let jaw = frames[0].iter().find(|(name, _)| name == "char_JawOpen").unwrap().1;
        assert!((jaw - 0.2 * f as f32).abs() < 1e-6);
    }

    // Hostile datagrams: each dropped with its reason; the loop keeps serving.
    let good = packet("iPhone", 9, 0.3).encode();
    let mut nan = packet("iPhone", 9, 0.3);
    nan.values[3] = f32::NAN;
    let mut wrong_version = good.clone();
    wrong_version[0] = 5;
    let mut huge_name = good.clone();
    huge_name[1..5].copy_from_slice(&1_000_000i32.to_be_bytes());
    let mut long_subject = vec![6u8];
    long_subject.extend(36i32.to_be_bytes());
    long_subject.extend(device_id_for("x").as_bytes());
    long_subject.extend(200i32.to_be_bytes());
    long_subject.extend(vec![b's'; 200]);
    for datagram in [
        &good[..good.len() - 3],
        &nan.encode()[..],
        &wrong_version,
        &huge_name,
        &long_subject,
        b"",
        &[0xff; 1000],
    ] {
        send.send_to(datagram, run.address).unwrap();
    }
    send.send_to(b"not osc at all", run.vmc_address).unwrap();
    // A frame the handler refuses is counted, not fatal.
    let mut refused = packet("iPhone", 10, 0.3);
    refused.values[0] = 1.0;
    send.send_to(&refused.encode(), run.address).unwrap();

    // Seventeen subjects: the first sixteen are kept apart, the seventeenth is dropped.
    for s in 0..17 {
        send.send_to(&packet(&format!("performer {s}"), 100, 0.01 * s as f32).encode(), run.address).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    // A flood: 20,000 packets as fast as one thread sends them.
    for f in 0..20_000 {
        send.send_to(&packet("iPhone", 1000 + f, 0.4).encode(), run.address).unwrap();
    }
    std::thread::sleep(Duration::from_millis(1500));
    run.stop.store(true, Ordering::Relaxed);
    let served = run.thread.join().unwrap();
    let stats = &served.stats;
    eprintln!("{stats}");
    for reason in [
        "truncated",
        "NaN or infinite value",
        "wrong version",
        "name length",
        "not OSC",
        "not retargeted",
        "too many subjects",
    ] {
        assert!(stats.dropped.get(reason).copied().unwrap_or(0) >= 1, "{reason} not counted: {stats}");
    }
    assert!(stats.dropped["name length"] >= 2 && stats.dropped["truncated"] >= 2, "{stats}");
    // What came in is either out, dropped, or lost by the kernel under the flood — never more.
    assert!(stats.frames_out + stats.dropped_total() <= stats.packets_in, "{stats}");
    assert!(stats.frames_out >= 5 + 16);
    // Subjects apart: the iPhone and fifteen performers, no more.
    let seen = run.seen.lock().unwrap();
    let subjects: std::collections::BTreeSet<usize> = seen.iter().map(|(s, _)| *s).collect();
    assert_eq!(subjects.len(), 16, "{subjects:?}");
    assert_eq!(served.recorded.len(), 16);
    assert_eq!(served.recorded[0].subject.as_ref().unwrap().name, "iPhone");
    assert!((served.recorded[0].rate_hz - 60.0).abs() < 1e-9);
    assert_eq!(served.recorded[1].frames.len(), 1);
    assert!((served.recorded[1].frames[0][17] - 0.0).abs() < 1e-6);
    assert!(stats.latency.count() == stats.frames_out);
}
