//! `faceretarget live`: the arguments resolved into a [`live::Server`] and a
//! [`retarget::stream::LiveRetargeter`], the status line, and the recorded takes.

use crate::args::LiveArgs;
use crate::setup;
use anyhow::{bail, Context, Result};
use blendshape::{Animation, ChannelMap, Smoothing};
use live::packet::{ANGLES, SHAPES};
use live::{Server, ServerOptions};
use retarget::retargeter::{NetworkRetargeter, RetargetOptions};
use retarget::stream::LiveRetargeter;
use std::io::Write;
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};

/// `PORT` (every interface) or `ADDRESS:PORT`, to listen on.
fn listen_address(text: &str, flag: &str) -> Result<SocketAddr> {
    if let Ok(port) = text.parse::<u16>() {
        return Ok(SocketAddr::from(([0, 0, 0, 0], port)));
    }
    text.parse().with_context(|| format!("{flag} {text}: expected PORT or ADDRESS:PORT"))
}

/// `HOST:PORT` or, with a default port, `HOST`, to send to.
fn send_address(text: &str, flag: &str, default_port: Option<u16>) -> Result<SocketAddr> {
    let with_port = match default_port {
        Some(port) if !text.contains(':') => format!("{text}:{port}"),
        _ => text.to_string(),
    };
    with_port
        .to_socket_addrs()
        .with_context(|| format!("{flag} {text}: expected HOST:PORT"))?
        .next()
        .with_context(|| format!("{flag} {text}: the host has no address"))
}

/// The file a subject's take is written to: `record` for the first, `record`'s stem with the
/// subject's name for each further one.
fn record_path(record: &Path, index: usize, subject: &str) -> PathBuf {
    if index == 0 {
        return record.to_path_buf();
    }
    let clean: String =
        subject.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
    let stem = record.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let extension = record.extension().map(|e| format!(".{}", e.to_string_lossy())).unwrap_or_default();
    record.with_file_name(format!("{stem}.{index}-{clean}{extension}"))
}

pub fn run(args: LiveArgs, force: bool) -> Result<()> {
    let listen = match args.listen.as_str() {
        "none" => None,
        text => Some(listen_address(text, "--listen")?),
    };
    let listen_vmc = args.listen_vmc.as_deref().map(|t| listen_address(t, "--listen-vmc")).transpose()?;
    let send_livelink =
        args.send_livelink.as_deref().map(|t| send_address(t, "--send-livelink", None)).transpose()?;
    let send_vmc = args
        .send_vmc
        .as_deref()
        .map(|t| send_address(t, "--send-vmc", Some(live::vmc::DEFAULT_PORT)))
        .transpose()?;
    if let Some(record) = &args.record {
        let inputs = setup::inputs(
            &args.profile.as_deref().into_iter().collect::<Vec<_>>(),
            &args.target.iter().collect::<Vec<_>>(),
            args.model.as_deref(),
        )?;
        retarget::check_output_is_not_an_input(
            record,
            &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
        )?;
        retarget::check_output_is_new(record, force)?;
        retarget::check_output_is_writable(record)?;
    }
    let setup = setup::resolve(args.model.as_deref(), None, args.target.as_ref(), None)?;
    let profile = args.profile.as_deref().map(blendshape::Profile::read).transpose()?.unwrap_or_default();
    let (target_spec, target) = &setup.target;
    if let Some(record) = &args.record {
        retarget::check_take_output(record, target_spec, target)?;
    }
    let mut chain = "";
    let mut retargeter = match (&setup.models, &setup.source) {
        (Some(models), Some((_, source))) => {
            let nets = NetworkRetargeter::from_models(source, target, models)?
                .with_options(RetargetOptions { smoothing: Smoothing::Off, profile: profile.clone() })?;
            chain = nets.chain();
            LiveRetargeter::networks(nets, args.smooth)?
        }
        _ => LiveRetargeter::by_name(target, profile.clone())?,
    };
    let view = match &args.view {
        Some(text) => {
            let address = crate::view::view_address(text, "--view")?;
            let input = retargeter.input_rig();
            let performer = if setup.models.is_some() { "performer" } else { "performer, by name" };
            let heads = vec![webview::Head::new(performer, input), webview::Head::new("character", target)];
            let title = format!("live: {} → {}", input.name(), target.name());
            Some(webview::ViewServer::start(address, webview::Scene { title, heads, plotted: 1 }, None)?)
        }
        None => None,
    };
    let shapes: Vec<String> = SHAPES.iter().map(|s| s.to_string()).collect();
    if listen.is_some() {
        let report = retarget::method::NameMatching::new(retargeter.input_rig()).map(&shapes).report;
        if report.matched.is_empty() {
            bail!(
                "none of Live Link Face's ARKit channels matches a shape of the rig {} by name",
                retargeter.input_rig().name()
            );
        }
    }
    let target_names: Vec<&str> = target.shape_names().collect();
    let to_arkit = ChannelMap::by_name(&target_names, &SHAPES);
    let livelink_channels: Vec<Vec<(usize, f32)>> = to_arkit.rows().to_vec();
    let arkit_sent = livelink_channels.iter().filter(|r| !r.is_empty()).count();
    if send_livelink.is_some() && arkit_sent == 0 {
        bail!(
            "the character {} has no shape named as an ARKit one: its Live Link Face packets would be all \
             zero (send its own expression names with --send-vmc)",
            target.name()
        );
    }
    let server = Server::bind(ServerOptions {
        listen_livelink: listen,
        listen_vmc,
        send_livelink,
        send_vmc,
        subject: args.subject.clone(),
        livelink_channels,
        record: args.record.is_some(),
    })?;
    let how = match &setup.models {
        Some(_) => format!("through {chain}, neutral-calibrated, smoothing {}", args.smooth),
        None => "by channel names".to_string(),
    };
    println!("retargeting onto {} ({} shapes) {how}", target.name(), target.shape_count());
    if let Some(to) = send_livelink {
        println!(
            "sending Live Link Face to {to} ({arkit_sent} of {} ARKit shapes from the character)",
            SHAPES.len()
        );
    }
    if let Some(to) = send_vmc {
        println!("sending VMC to {to} ({} expressions, head and eye bones)", target.shape_count());
    }
    if let Some(at) = server.livelink_address() {
        println!("listening for Live Link Face on {at}");
    }
    if let Some(at) = server.vmc_address() {
        println!("listening for VMC on {at}");
    }
    if let Some(view) = &view {
        println!("view: open {}", view.url());
    }
    println!(
        "Ctrl-C stops{}",
        args.record.as_ref().map(|r| format!(" and writes {}", r.display())).unwrap_or_default()
    );
    std::io::stdout().flush()?;
    let stop = crate::stop_flag();
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let status_line = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let served = match &view {
        Some(view) => {
            let mut viewed = Viewed {
                retargeter: &mut retargeter,
                view,
                started: std::time::Instant::now(),
                frames: 0,
                status: status_line.clone(),
            };
            server.run(&mut viewed, stop, &mut |stats| {
                *status_line.lock().unwrap_or_else(|e| e.into_inner()) = stats.to_string();
                if terminal {
                    eprint!("\r{stats} · {}\x1b[K", view.stats());
                }
            })
        }
        None => server.run(&mut retargeter, stop, &mut |stats| {
            if terminal {
                eprint!("\r{stats}\x1b[K");
            }
        }),
    };
    if terminal {
        eprintln!();
    }
    println!("{}", served.stats);
    if let Some(view) = &view {
        println!("{}", view.stats());
    }
    let Some(record) = &args.record else { return Ok(()) };
    if served.recorded.is_empty() {
        println!("nothing was sent: {} not written", record.display());
        return Ok(());
    }
    let channels: Vec<String> =
        target.shape_names().map(str::to_string).chain(ANGLES.iter().map(|a| a.to_string())).collect();
    for (i, recorded) in served.recorded.iter().enumerate() {
        let subject = recorded.subject.as_ref().map(|s| s.name.as_str()).unwrap_or("subject");
        let with_angles = recorded.angles.len() == recorded.frames.len();
        let take = if with_angles {
            let values =
                recorded.frames.iter().zip(&recorded.angles).flat_map(|(f, a)| f.iter().chain(a).copied());
            Animation::new(channels.clone(), recorded.rate_hz as f32, values.collect())?
        } else {
            let names = channels[..target.shape_count()].to_vec();
            Animation::new(names, recorded.rate_hz as f32, recorded.frames.concat())?
        };
        let path = record_path(record, i, subject);
        if i > 0 {
            retarget::check_output_is_new(&path, force)?;
        }
        retarget::write_take(&take, subject, target_spec, target, &profile.nodes, &path)?;
        println!("wrote {} frames of {subject} to {}", take.frame_count(), path.display());
    }
    Ok(())
}

/// The retargeter, with every frame also shown in the browser: the performer's channels on the
/// input rig by name beside the character's retargeted weights.
struct Viewed<'a, 'r> {
    retargeter: &'a mut LiveRetargeter<'r>,
    view: &'a webview::ViewServer,
    started: std::time::Instant,
    frames: u64,
    /// The loop's latest status line, for the page.
    status: std::sync::Arc<std::sync::Mutex<String>>,
}

impl live::FrameHandler for Viewed<'_, '_> {
    fn channels(&self) -> &[String] {
        live::FrameHandler::channels(self.retargeter)
    }

    fn frame(&mut self, input: &live::InputFrame) -> std::result::Result<Vec<f32>, String> {
        let weights = live::FrameHandler::frame(self.retargeter, input)?;
        let performer = self.retargeter.last_input_weights().to_vec();
        let frame = webview::Frame {
            index: self.frames,
            time_s: self.started.elapsed().as_secs_f64(),
            weights: vec![performer, weights.clone()],
            angles: input.angles,
            status: self.status.lock().unwrap_or_else(|e| e.into_inner()).clone(),
        };
        self.frames += 1;
        // A frame the page cannot show (not finite) is not sent anywhere else either.
        self.view.publish(&frame).map_err(|e| format!("view: {e}"))?;
        Ok(weights)
    }
}
