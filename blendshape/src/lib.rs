//! Blendshape rigs and facial animations.
//!
//! The main types:
//! - [`Rig`]: a neutral mesh `b0`, named delta shapes `Δ_k = b_k − b0` (stored dense or sparse
//!   per shape, whichever evaluates faster; evaluation does not care), triangles and optional
//!   per-corner UVs. [`Rig::evaluate`] computes `V(w) = b0 + Σ_k w_k Δ_k`; [`Rig::adjoint`] its
//!   transpose `dL/dw_k = Σ_v <dL/dV_v, Δ_kv>`, which carries a rendering loss back to weights.
//! - Loaders: [`Manifest`] (a small TOML file naming the files, the region to keep and the
//!   shapes), [`load_obj_set`] (ICT-FaceKit: one full OBJ per shape), [`load_makehuman`]
//!   (MakeHuman base OBJ + sparse `.target` files), [`gltf`] characters (a VRM avatar's shapes
//!   are its expressions, [`vrm`]), and [`procedural`] built-in faces that need no files.
//! - [`Animation`]: channels × frames at a frame rate, read and written as Live Link Face CSV or
//!   JSON; [`ChannelMap`] matches channel names across conventions (`eyeBlinkLeft`,
//!   `EyeBlinkLeft`, `eyeBlink_L`) and reports what did not match.
//! - [`ExpressionSpace`]: seeded sampling of sparse valid poses and smooth animations;
//!   [`PoseMixture`]: training poses drawn from regimes that look like performances (rest,
//!   subtle, speech, sparse, dense); [`TakeStyle`]: generated takes of distinct styles.
//! - [`RbfMap`]: RBF cross-mapping from paired example poses, the example-based baseline.
//! - [`temporal`]: the One-Euro filter ([`Smoothing`]) and the jitter measure, for takes over
//!   time; [`Profile`]: a target's calibration (gain, offset, limits per channel) from TOML.
//!
//! ```
//! use blendshape::{procedural, ChannelMap, ExpressionSpace, AnimationStyle};
//!
//! let source = procedural::builtin("ada").unwrap().rig;
//! let target = procedural::builtin("ben").unwrap().rig;
//! let names: Vec<&str> = source.shape_names().collect();
//! let space = ExpressionSpace::for_names(&names);
//! let animation = space.sample_animation(60, 30.0, AnimationStyle::default(), 42).unwrap();
//!
//! // Name matching (the simplest baseline) maps the source channels onto the target's shapes.
//! let map = ChannelMap::by_name(animation.channels(), &target.shape_names().collect::<Vec<_>>());
//! let mut weights = vec![0.0; target.shape_count()];
//! map.apply(animation.frame(30), &mut weights);
//! let vertices = target.evaluate(&weights).unwrap();
//! assert_eq!(vertices.len(), target.vertex_count());
//! ```
//!
//! Vertex normals and their adjoint live in the `raster` crate, which needs them for any mesh,
//! blendshape or not; this crate stops at positions.

pub mod animation;
pub mod error;
mod fsutil;
pub mod gltf;
#[doc(hidden)]
pub mod kernels;
pub mod layout;
pub mod manifest;
pub mod meshopt;
pub mod mixture;
pub mod names;
pub mod obj;
pub mod procedural;
pub mod profile;
pub mod rbf;
pub mod rig;
pub mod sampling;
pub mod target;
pub mod temporal;
pub mod vrm;

pub use animation::Animation;
pub use error::{AnimationError, LoadError, Location, RigError};
pub use fsutil::{read_limited, read_text, MAX_DECOMPRESSED_BYTES, MAX_INPUT_BYTES};
pub use manifest::{load_makehuman, load_obj_set, EmptyShapes, IdentitySpec, Manifest};
pub use mixture::{PoseMixture, Regime, TakeStyle};
pub use names::{channel_key, ChannelKey, ChannelMap, MatchKind, MatchReport, Side};
pub use profile::{ChannelCalibration, Profile, RotationNodes};
pub use rbf::RbfMap;
pub use rig::{Delta, Rig, Shape, Units, Uvs, WeightPolicy};
pub use sampling::{AnimationStyle, ExpressionSpace};
pub use temporal::{OneEuro, Smoothing, StreamSmoother};
