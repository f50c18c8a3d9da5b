//! The live loop ([`Server`]): receive frames on UDP (Live Link Face packets, VMC), hand each to a
//! [`FrameHandler`] (the retargeter), send what it returns (Live Link Face packets, VMC), and
//! count everything ([`Stats`]).
//!
//! One thread per input socket decodes datagrams and leaves each subject's newest frame in a
//! slot; the calling thread takes the slots in arrival order and runs the handler. When frames
//! come faster than the handler runs, a subject's older frame is replaced by its newer one
//! (counted as `superseded`): memory is one frame per subject, at most [`MAX_SUBJECTS`]
//! subjects, whatever arrives.

use crate::packet::{self, FrameTime, Packet, SHAPES, VALUE_COUNT};
use crate::stats::Stats;
use crate::vmc::{self, Bone, VmcFrame, VmcReader};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The most subjects (performers) one server keeps apart; frames of further ones are dropped.
pub const MAX_SUBJECTS: usize = 16;

/// The Live Link Face app's default port.
pub const LIVELINK_PORT: u16 = 11111;

/// How often the receive threads look at the stop flag.
const POLL: Duration = Duration::from_millis(50);

/// The protocol a frame came in by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Protocol {
    /// Live Link Face packets.
    LiveLink,
    /// VMC over OSC.
    Vmc,
}

/// Who a frame is of: subjects are kept apart by protocol, device and subject name.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Subject {
    /// How it came.
    pub protocol: Protocol,
    /// The device id (Live Link Face) or the sender's address (VMC).
    pub device: String,
    /// The subject name (Live Link Face) or `vmc`.
    pub name: String,
}

/// One frame received.
#[derive(Debug, Clone)]
pub struct InputFrame {
    /// Which subject it is of: an index from 0, in the order subjects first came.
    pub subject: usize,
    /// The channel names of `values`.
    pub channels: Arc<Vec<String>>,
    /// Weights, one per channel.
    pub values: Vec<f32>,
    /// The head and eye angles ([`packet::ANGLES`], radians), when the protocol carries them.
    pub angles: Option<[f32; 9]>,
    /// The time since this subject's frame before (the packet's frame period for Live Link
    /// Face; between arrivals, within 1 ms to 100 ms, for VMC).
    pub period_s: f64,
    /// The capture time the packet carried (Live Link Face).
    pub time: Option<FrameTime>,
    /// When the datagram arrived.
    pub arrived: Instant,
}

/// Runs per frame: the retargeter.
pub trait FrameHandler {
    /// The target's channel names, in the order [`FrameHandler::frame`] returns weights.
    fn channels(&self) -> &[String];
    /// The target weights of one frame, or why it cannot be retargeted (counted, not fatal).
    fn frame(&mut self, input: &InputFrame) -> Result<Vec<f32>, String>;
}

/// Where frames come from and go.
#[derive(Debug, Clone, Default)]
pub struct ServerOptions {
    /// Listen for Live Link Face packets here.
    pub listen_livelink: Option<SocketAddr>,
    /// Listen for VMC here.
    pub listen_vmc: Option<SocketAddr>,
    /// Send Live Link Face packets here.
    pub send_livelink: Option<SocketAddr>,
    /// Send VMC here.
    pub send_vmc: Option<SocketAddr>,
    /// The subject name of the Live Link Face packets sent (default: the input subject's).
    pub subject: Option<String>,
    /// For each of [`SHAPES`], the target channels sent in its place, `(channel, weight)`
    /// summed (empty: sent as 0).
    pub livelink_channels: Vec<Vec<(usize, f32)>>,
    /// Keep every frame sent, per subject ([`Served::recorded`]).
    pub record: bool,
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A socket could not be bound.
    #[error("listening on {address}: {source}")]
    Bind {
        /// The address.
        address: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// Nothing to listen on.
    #[error("nothing to listen on: give a Live Link Face or a VMC address")]
    NoInput,
    /// The Live Link Face channel map does not have one entry per shape.
    #[error("the Live Link Face channel map has {0} entries, not {n}", n = SHAPES.len())]
    ChannelMap(usize),
}

/// One subject's frames sent, for `--record`.
#[derive(Debug, Clone, Default)]
pub struct Recorded {
    /// The subject.
    pub subject: Option<Subject>,
    /// The frame rate of its first frame.
    pub rate_hz: f64,
    /// Per frame: the target weights.
    pub frames: Vec<Vec<f32>>,
    /// Per frame: the head and eye angles, when the input carried them.
    pub angles: Vec<[f32; 9]>,
}

/// What a finished run of the server leaves.
#[derive(Debug, Clone, Default)]
pub struct Served {
    /// The counts.
    pub stats: Stats,
    /// Per subject (in the order they came), what was sent, if [`ServerOptions::record`].
    pub recorded: Vec<Recorded>,
}

/// The slots the receive threads fill and the loop empties.
#[derive(Default)]
struct Inbox {
    subjects: Vec<Subject>,
    /// Per subject: its newest frame not yet handled.
    pending: Vec<Option<InputFrame>>,
    /// Per subject: when its frame before arrived (VMC periods).
    last_arrival: Vec<Option<Instant>>,
    /// Subjects with a pending frame, in arrival order.
    order: Vec<usize>,
    stats: Stats,
}

impl Inbox {
    fn subject_index(&mut self, subject: Subject) -> Option<usize> {
        if let Some(i) = self.subjects.iter().position(|s| *s == subject) {
            return Some(i);
        }
        if self.subjects.len() == MAX_SUBJECTS {
            return None;
        }
        self.subjects.push(subject);
        self.pending.push(None);
        self.last_arrival.push(None);
        Some(self.subjects.len() - 1)
    }

    fn put(&mut self, frame: InputFrame) {
        let s = frame.subject;
        if self.pending[s].replace(frame).is_some() {
            self.stats.drop("superseded");
        } else {
            self.order.push(s);
        }
    }
}

struct Shared {
    inbox: Mutex<Inbox>,
    ready: Condvar,
}

impl Shared {
    fn inbox(&self) -> std::sync::MutexGuard<'_, Inbox> {
        // A panicking receive thread leaves counts, not broken invariants: keep going.
        self.inbox.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn bind(address: SocketAddr) -> Result<UdpSocket, ServeError> {
    let socket = UdpSocket::bind(address).map_err(|source| ServeError::Bind { address, source })?;
    socket.set_read_timeout(Some(POLL)).map_err(|source| ServeError::Bind { address, source })?;
    Ok(socket)
}

/// Receives Live Link Face packets until `stop`.
fn receive_livelink(socket: UdpSocket, shared: Arc<Shared>, stop: Arc<AtomicBool>) {
    let channels: Arc<Vec<String>> = Arc::new(SHAPES.iter().map(|s| s.to_string()).collect());
    let mut buffer = vec![0u8; 65_536];
    while !stop.load(Ordering::Relaxed) {
        let Ok((length, _from)) = socket.recv_from(&mut buffer) else { continue };
        let arrived = Instant::now();
        let decoded = Packet::decode(&buffer[..length]);
        let mut inbox = shared.inbox();
        inbox.stats.packets_in += 1;
        let packet = match decoded {
            Ok(p) => p,
            Err(e) => {
                inbox.stats.drop(e.reason());
                continue;
            }
        };
        let subject = Subject {
            protocol: Protocol::LiveLink,
            device: packet.device_id.clone(),
            name: packet.subject.clone(),
        };
        let Some(index) = inbox.subject_index(subject) else {
            inbox.stats.drop("too many subjects");
            continue;
        };
        let mut angles = [0.0; 9];
        angles.copy_from_slice(&packet.values[SHAPES.len()..]);
        inbox.put(InputFrame {
            subject: index,
            channels: channels.clone(),
            values: packet.values[..SHAPES.len()].to_vec(),
            angles: Some(angles),
            period_s: 1.0 / packet.time.rate(),
            time: Some(packet.time),
            arrived,
        });
        drop(inbox);
        shared.ready.notify_one();
    }
}

/// Receives VMC until `stop`; each sender address is a subject.
fn receive_vmc(socket: UdpSocket, shared: Arc<Shared>, stop: Arc<AtomicBool>) {
    let mut readers: Vec<(SocketAddr, VmcReader)> = Vec::new();
    let mut buffer = vec![0u8; 65_536];
    while !stop.load(Ordering::Relaxed) {
        let Ok((length, from)) = socket.recv_from(&mut buffer) else { continue };
        let arrived = Instant::now();
        let reader = match readers.iter().position(|(a, _)| *a == from) {
            Some(i) => &mut readers[i].1,
            None if readers.len() < MAX_SUBJECTS => {
                readers.push((from, VmcReader::default()));
                &mut readers.last_mut().expect("just pushed").1
            }
            None => {
                let mut inbox = shared.inbox();
                inbox.stats.packets_in += 1;
                inbox.stats.drop("too many subjects");
                continue;
            }
        };
        let frames = reader.read(&buffer[..length]);
        let mut inbox = shared.inbox();
        inbox.stats.packets_in += 1;
        let frames = match frames {
            Ok(f) => f,
            Err(e) => {
                inbox.stats.drop(e.reason());
                continue;
            }
        };
        let subject = Subject { protocol: Protocol::Vmc, device: from.to_string(), name: "vmc".into() };
        let Some(index) = inbox.subject_index(subject) else {
            inbox.stats.drop("too many subjects");
            continue;
        };
        for values in frames {
            let period_s = inbox.last_arrival[index]
                .map(|t| arrived.duration_since(t).as_secs_f64().clamp(1e-3, 0.1))
                .unwrap_or(1.0 / 60.0);
            inbox.last_arrival[index] = Some(arrived);
            let (names, values): (Vec<String>, Vec<f32>) = values.into_iter().unzip();
            inbox.put(InputFrame {
                subject: index,
                channels: Arc::new(names),
                values,
                angles: None,
                period_s,
                time: None,
                arrived,
            });
        }
        drop(inbox);
        shared.ready.notify_one();
    }
}

/// The server's sockets, bound: [`Server::bind`] then [`Server::run`].
pub struct Server {
    options: ServerOptions,
    livelink: Option<UdpSocket>,
    vmc: Option<UdpSocket>,
    out: UdpSocket,
}

impl Server {
    /// Binds every socket `options` names (port 0: any free port), so a bad address fails
    /// before anything runs.
    pub fn bind(options: ServerOptions) -> Result<Server, ServeError> {
        if options.listen_livelink.is_none() && options.listen_vmc.is_none() {
            return Err(ServeError::NoInput);
        }
        if options.send_livelink.is_some() && options.livelink_channels.len() != SHAPES.len() {
            return Err(ServeError::ChannelMap(options.livelink_channels.len()));
        }
        let livelink = options.listen_livelink.map(bind).transpose()?;
        let vmc = options.listen_vmc.map(bind).transpose()?;
        let any: SocketAddr = "0.0.0.0:0".parse().expect("a valid address");
        let out = UdpSocket::bind(any).map_err(|source| ServeError::Bind { address: any, source })?;
        Ok(Server { options, livelink, vmc, out })
    }

    /// Where Live Link Face packets are received.
    pub fn livelink_address(&self) -> Option<SocketAddr> {
        self.livelink.as_ref().and_then(|s| s.local_addr().ok())
    }

    /// Where VMC is received.
    pub fn vmc_address(&self) -> Option<SocketAddr> {
        self.vmc.as_ref().and_then(|s| s.local_addr().ok())
    }

    /// Runs the server until `stop` is set: receives, retargets with `handler`, sends, and
    /// calls `status` with the counts about once a second and once at the end.
    pub fn run(
        self,
        handler: &mut dyn FrameHandler,
        stop: Arc<AtomicBool>,
        status: &mut dyn FnMut(&Stats),
    ) -> Served {
        let Server { options, livelink, vmc, out } = self;
        let shared = Arc::new(Shared { inbox: Mutex::new(Inbox::default()), ready: Condvar::new() });
        let mut threads = Vec::new();
        if let Some(socket) = livelink {
            let (shared, stop) = (shared.clone(), stop.clone());
            threads.push(std::thread::spawn(move || receive_livelink(socket, shared, stop)));
        }
        if let Some(socket) = vmc {
            let (shared, stop) = (shared.clone(), stop.clone());
            threads.push(std::thread::spawn(move || receive_vmc(socket, shared, stop)));
        }
        let target_channels = handler.channels().to_vec();
        let mut recorded: Vec<Recorded> = Vec::new();
        let mut last_status = Instant::now();
        let mut sent_stats = Stats::default();
        while !stop.load(Ordering::Relaxed) {
            let next = {
                let mut inbox = shared.inbox();
                if inbox.order.is_empty() {
                    inbox = shared.ready.wait_timeout(inbox, POLL).unwrap_or_else(|e| e.into_inner()).0;
                }
                if inbox.order.is_empty() {
                    None
                } else {
                    let s = inbox.order.remove(0);
                    let subject = inbox.subjects[s].clone();
                    inbox.pending[s].take().map(|f| (f, subject))
                }
            };
            if let Some((frame, subject)) = next {
                match handler.frame(&frame) {
                    Ok(weights) => {
                        if let Some(to) = options.send_livelink {
                            let name = options.subject.clone().unwrap_or_else(|| subject.name.clone());
                            let _ = out.send_to(
                                &livelink_packet(&options, &frame, &weights, &name, sent_stats.frames_out),
                                to,
                            );
                        }
                        if let Some(to) = options.send_vmc {
                            let _ = out.send_to(
                                &vmc::encode_frame(&vmc_frame(&target_channels, &frame, &weights)),
                                to,
                            );
                        }
                        sent_stats.frames_out += 1;
                        sent_stats.latency.record(frame.arrived.elapsed());
                        if options.record {
                            while recorded.len() <= frame.subject {
                                recorded.push(Recorded::default());
                            }
                            let r = &mut recorded[frame.subject];
                            if r.subject.is_none() {
                                r.subject = Some(subject);
                                r.rate_hz = 1.0 / frame.period_s;
                            }
                            r.frames.push(weights);
                            if let Some(a) = frame.angles {
                                r.angles.push(a);
                            }
                        }
                    }
                    Err(_) => sent_stats.drop("not retargeted"),
                }
            }
            if last_status.elapsed() >= Duration::from_secs(1) {
                status(&merged(&shared.inbox().stats, &sent_stats));
                last_status = Instant::now();
            }
        }
        for t in threads {
            let _ = t.join();
        }
        let stats = merged(&shared.inbox().stats, &sent_stats);
        status(&stats);
        recorded.retain(|r| r.subject.is_some());
        Served { stats, recorded }
    }
}

/// The Live Link Face packet of a retargeted frame: the target channels in the shapes'
/// places ([`ServerOptions::livelink_channels`]), the input's angles and capture time.
fn livelink_packet(
    options: &ServerOptions,
    frame: &InputFrame,
    weights: &[f32],
    subject: &str,
    sent: u64,
) -> Vec<u8> {
    let mut values = [0.0f32; VALUE_COUNT];
    for (slot, sources) in values.iter_mut().zip(&options.livelink_channels) {
        *slot = sources.iter().map(|&(c, w)| w * weights.get(c).copied().unwrap_or(0.0)).sum();
    }
    values[SHAPES.len()..].copy_from_slice(&frame.angles.unwrap_or([0.0; 9]));
    let time = frame.time.unwrap_or(FrameTime {
        frame: sent as i32,
        sub_frame: 0.0,
        rate_numerator: 60,
        rate_denominator: 1,
    });
    Packet { device_id: packet::device_id_for(subject), subject: subject.into(), time, values }.encode()
}

/// The VMC frame of a retargeted frame: every target channel by name, the head and eyes as
/// bones when the input carried angles.
fn vmc_frame(channels: &[String], frame: &InputFrame, weights: &[f32]) -> VmcFrame {
    let mut out = VmcFrame {
        values: channels.iter().cloned().zip(weights.iter().copied()).collect(),
        bones: Vec::new(),
    };
    if let Some(a) = frame.angles {
        for (name, at) in [("Head", 0), ("LeftEye", 3), ("RightEye", 6)] {
            out.bones.push(Bone {
                name: name.into(),
                rotation: vmc::euler_to_quaternion(a[at], a[at + 1], a[at + 2]),
            });
        }
    }
    out
}

/// The receive side's counts with the loop's.
fn merged(received: &Stats, sent: &Stats) -> Stats {
    let mut stats = received.clone();
    stats.frames_out = sent.frames_out;
    stats.latency = sent.latency.clone();
    for (reason, n) in &sent.dropped {
        *stats.dropped.entry(reason).or_default() += n;
    }
    stats
}
