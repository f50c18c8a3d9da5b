//! Progress bars on stderr (hidden when asked, so tests and scripts stay quiet).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `total` steps starting at `position`.
pub fn bar(total: u64, position: u64, visible: bool) -> ProgressBar {
    if !visible {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total).with_position(position);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg} (eta {eta})")
            .expect("valid progress template"),
    );
    bar
}
