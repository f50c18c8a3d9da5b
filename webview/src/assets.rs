//! The page's files, built into the binary: nothing is fetched at run time. three.js is
//! vendored from npm (`cargo xtask vendor-three` writes `assets/vendor/three`).

/// The page.
pub const INDEX_HTML: &[u8] = include_bytes!("../assets/index.html");
/// The page's script: heads, curves, live socket and take playback.
pub const VIEW_JS: &[u8] = include_bytes!("../assets/view.js");
/// three.js's module build.
pub const THREE_MODULE: &[u8] = include_bytes!("../assets/vendor/three/three.module.min.js");
/// three.js's core, which the module build imports.
pub const THREE_CORE: &[u8] = include_bytes!("../assets/vendor/three/three.core.min.js");
/// The three.js version vendored.
pub const THREE_VERSION: &str = "0.182.0";
