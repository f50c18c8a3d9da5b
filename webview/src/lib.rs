//! The browser view: heads side by side in a web page, moving live or playing a take.
//!
//! - [`Scene`]: the heads the page draws, each a rig's mesh and shapes under a label
//!   ([`Head`]); [`Frame`]: one live frame of every head's weights, the head and eye angles
//!   and a status line; [`Take`]: a whole recorded take for the page to play and scrub.
//! - [`ViewServer`]: serves the page (three.js vendored into the binary, [`assets`]), the
//!   scene, and frames over a WebSocket; counts pages, frames and everything pages send
//!   ([`ViewStats`]); memory is bounded whatever pages do.
//!
//! Every frame and take is checked against the scene (one weight per shape of each head, all
//! finite) before a page sees it.
//!
//! ```no_run
//! use blendshape::procedural;
//! use webview::{Frame, Head, Scene, ViewServer};
//!
//! let rig = procedural::builtin("ada").unwrap().rig;
//! let scene = Scene { title: "ada".into(), heads: vec![Head::new("source", &rig)], plotted: 0 };
//! let view = ViewServer::start("127.0.0.1:0".parse().unwrap(), scene, None).unwrap();
//! println!("open {}", view.url());
//! let weights = vec![vec![0.5; rig.shape_count()]];
//! view.publish(&Frame { index: 0, time_s: 0.0, weights, angles: None, status: String::new() }).unwrap();
//! ```

pub mod assets;
pub mod scene;
pub mod server;

pub use scene::{Angles, Frame, Head, Scene, Take};
pub use server::{ViewServer, ViewStats};

use std::net::SocketAddr;

/// Why the view cannot serve or a frame cannot be shown.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// The address could not be bound.
    #[error("serving the view on {address}: {source}")]
    Bind {
        /// The address.
        address: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The server's thread or runtime could not start.
    #[error("starting the view's server: {0}")]
    Runtime(std::io::Error),
    /// The scene has no heads, or plots one it does not have.
    #[error("the view plots head {plotted} of {heads}")]
    Plotted {
        /// The head plotted.
        plotted: usize,
        /// Heads in the scene.
        heads: usize,
    },
    /// Weights for another number of heads than the scene's.
    #[error("weights for {got} heads, the view shows {expected}")]
    HeadCount {
        /// The scene's heads.
        expected: usize,
        /// Rows given.
        got: usize,
    },
    /// Weights for another number of shapes than the head's.
    #[error("{got} weights for the head {head:?}, which has {expected}")]
    WeightCount {
        /// The head's label.
        head: String,
        /// Weights it takes.
        expected: usize,
        /// Weights given.
        got: usize,
    },
    /// A weight or angle is NaN or infinite.
    #[error("{channel} of {head:?} is not finite")]
    NotFinite {
        /// The head's label.
        head: String,
        /// The channel.
        channel: String,
    },
    /// A take's angles are not one per frame.
    #[error("{got} angle rows for a take of {expected} frames")]
    AngleCount {
        /// Frames.
        expected: usize,
        /// Rows given.
        got: usize,
    },
    /// A take's frame rate is not a positive number.
    #[error("a take's frame rate must be positive, not {0}")]
    FrameRate(f32),
}
