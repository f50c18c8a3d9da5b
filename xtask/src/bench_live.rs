//! `cargo xtask bench-live --model DIR [--minutes N]`: `faceretarget live` (release) fed Live
//! Link Face packets at 60 fps over loopback — the 180 recorded frames of `dao.gesichter`, then
//! an N-minute stream of the same frames looped (default 10) — with its latency from a packet's
//! arrival to its frame's send (p50 / p99 / max, as `live` counts them), frames out against
//! frames in, its CPU share and resident memory after the first minute and at the end. Prints
//! a Markdown table (also `target/xtask/bench-live.md`). Each input runs twice, side by side:
//! alone, and with `--view` and a page (a WebSocket client) reading every frame.

use anyhow::{bail, Context, Result};
use std::io::{BufRead, BufReader, Read};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Clock ticks per second of `/proc/PID/stat`'s times (Linux's `USER_HZ`).
const TICKS_PER_SECOND: f64 = 100.0;

struct Running {
    child: Child,
    stdout: BufReader<std::process::ChildStdout>,
    address: SocketAddr,
    /// With `--view`: frames the page has read so far.
    page_frames: Option<Arc<AtomicU64>>,
}

/// Reads `live`'s stdout up to the line starting with `prefix`; returns the rest of it.
fn line_after(
    stdout: &mut BufReader<std::process::ChildStdout>,
    child: &mut Child,
    prefix: &str,
) -> Result<String> {
    loop {
        let mut line = String::new();
        if stdout.read_line(&mut line)? == 0 {
            bail!("live ended ({}) before it printed {prefix:?}", child.wait()?);
        }
        if let Some(rest) = line.trim().strip_prefix(prefix) {
            return Ok(rest.to_string());
        }
    }
}

/// A page reading the view's stream: a WebSocket client counting the frames it reads.
fn page(url: &str) -> Result<Arc<AtomicU64>> {
    let at = url.trim_start_matches("http://").trim_end_matches('/');
    let stream = std::net::TcpStream::connect(at)?;
    let (mut socket, _) = tungstenite::client(format!("ws://{at}/ws"), stream)?;
    let frames = Arc::new(AtomicU64::new(0));
    let counted = frames.clone();
    std::thread::spawn(move || {
        while let Ok(message) = socket.read() {
            if message.is_text() {
                counted.fetch_add(1, Ordering::Relaxed);
            }
        }
    });
    Ok(frames)
}

fn start(binary: &Path, model: &Path, back: SocketAddr, view: bool) -> Result<Running> {
    let mut command = Command::new(binary);
    command.args(["live", "--model"]).arg(model).args([
        "--listen",
        "127.0.0.1:0",
        "--send-livelink",
        &back.to_string(),
    ]);
    if view {
        command.args(["--view", "127.0.0.1:0"]);
    }
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {}", binary.display()))?;
    let mut stdout = BufReader::new(child.stdout.take().context("live's stdout")?);
    let address = line_after(&mut stdout, &mut child, "listening for Live Link Face on ")?.parse()?;
    let page_frames =
        if view { Some(page(&line_after(&mut stdout, &mut child, "view: open ")?)?) } else { None };
    Ok(Running { address, child, stdout, page_frames })
}

/// `(CPU seconds so far, resident MiB)` of a process.
fn usage(pid: u32) -> Result<(f64, f64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let after = &stat[stat.rfind(')').context("stat")? + 2..];
    let fields: Vec<&str> = after.split(' ').collect();
    let ticks: f64 = fields[11].parse::<f64>()? + fields[12].parse::<f64>()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let rss_kib: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .context("VmRSS")?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()?;
    Ok((ticks / TICKS_PER_SECOND, rss_kib / 1024.0))
}

struct Phase {
    label: String,
    sent: u64,
    received: u64,
    /// With `--view`: frames the page read.
    page: Option<u64>,
    stats: String,
    cpu_share: f64,
    rss_first_minute: Option<f64>,
    rss_end: f64,
}

/// Sends `frames` of `datagrams` (looped) at 60 fps to a fresh `live`, counting what comes back.
fn phase(
    binary: &Path,
    model: &Path,
    datagrams: &[Vec<u8>],
    frames: u64,
    label: &str,
    view: bool,
) -> Result<Phase> {
    let back = UdpSocket::bind("127.0.0.1:0")?;
    back.set_read_timeout(Some(Duration::from_millis(20)))?;
    let mut live = start(binary, model, back.local_addr()?, view)?;
    let pid = live.child.id();
    let send = UdpSocket::bind("127.0.0.1:0")?;
    let period = Duration::from_secs_f64(1.0 / 60.0);
    let (cpu_start, _) = usage(pid)?;
    let started = Instant::now();
    let (mut received, mut rss_first_minute) = (0u64, None);
    let mut buffer = vec![0u8; 65_536];
    for f in 0..frames {
        let deadline = started + period * f as u32;
        // Wait for replies until the frame's time, never past it (the pace is the point).
        loop {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            back.set_read_timeout(Some((deadline - now).max(Duration::from_micros(100))))?;
            if back.recv(&mut buffer).is_ok() {
                received += 1;
            }
        }
        send.send_to(&datagrams[f as usize % datagrams.len()], live.address)?;
        if rss_first_minute.is_none() && started.elapsed() >= Duration::from_secs(60) {
            rss_first_minute = Some(usage(pid)?.1);
        }
    }
    back.set_read_timeout(Some(Duration::from_millis(20)))?;
    let drain = Instant::now();
    while drain.elapsed() < Duration::from_millis(500) {
        if back.recv(&mut buffer).is_ok() {
            received += 1;
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let (cpu_end, rss_end) = usage(pid)?;
    Command::new("kill").args(["-INT", &pid.to_string()]).status()?;
    let mut rest = String::new();
    live.stdout.read_to_string(&mut rest)?;
    live.child.wait()?;
    let stats = rest.lines().find(|l| l.contains("packets in")).unwrap_or("").to_string();
    let page = live.page_frames.as_ref().map(|f| f.load(Ordering::Relaxed));
    let label = if view { format!("{label}, `--view` with a page reading") } else { label.to_string() };
    Ok(Phase {
        label,
        sent: frames,
        received,
        page,
        stats,
        cpu_share: (cpu_end - cpu_start) / wall,
        rss_first_minute,
        rss_end,
    })
}

pub fn bench_live(root: &Path) -> Result<()> {
    let args: Vec<String> = std::env::args().skip(2).collect();
    let (mut model, mut minutes) = (None, 10.0f64);
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        match (flag.as_str(), it.next()) {
            ("--model", Some(dir)) => model = Some(PathBuf::from(dir)),
            ("--minutes", Some(n)) => minutes = n.parse().with_context(|| format!("--minutes {n}"))?,
            _ => bail!("usage: cargo xtask bench-live --model DIR [--minutes N]"),
        }
    }
    let Some(model) = model else { bail!("usage: cargo xtask bench-live --model DIR [--minutes N]") };
    crate::run(Command::new("cargo").current_dir(root).args(["build", "--release", "-p", "cli"]))?;
    let binary = root.join("target/release/faceretarget");
    let recording_path = root.join("../shared/data/livelink/dao.gesichter");
    let recording = live::Recording::read(&recording_path)?;
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines().find_map(|l| {
                l.strip_prefix("model name").map(|m| m.trim_start_matches([' ', '\t', ':']).to_string())
            })
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0);
    let stream = format!("{minutes} min stream (the recording looped)");
    let inputs = [
        (recording.datagrams.len() as u64, "`dao.gesichter`, 180 frames"),
        ((minutes * 3600.0) as u64, &stream),
    ];
    let mut phases = Vec::new();
    for (frames, label) in inputs {
        for view in [false, true] {
            phases.push(phase(&binary, &model, &recording.datagrams, frames, label, view)?);
        }
    }
    let mut table = format!(
        "`live --model {}` on {cpu} ({cores} cores), packets at 60 fps over loopback\n\n\
         | input | frames sent / back (/ read by the page) | as `live` counts them | CPU share | memory after 1 min / at the end |\n|---|---|---|---|---|\n",
        model.display()
    );
    for p in &phases {
        table.push_str(&format!(
            "| {} | {} / {}{} | {} | {:.0}% | {} / {:.0} MiB |\n",
            p.label,
            p.sent,
            p.received,
            p.page.map_or(String::new(), |n| format!(" / {n}")),
            p.stats,
            100.0 * p.cpu_share,
            p.rss_first_minute.map_or("–".to_string(), |r| format!("{r:.0} MiB")),
            p.rss_end
        ));
    }
    print!("{table}");
    std::fs::create_dir_all(root.join("target/xtask"))?;
    std::fs::write(root.join("target/xtask/bench-live.md"), &table)?;
    Ok(())
}
