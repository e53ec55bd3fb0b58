//! Progress bars of the long commands (`sim`, `sweep`, `bench`) on stderr.
//!
//! A bar is drawn only when stderr is a terminal and `-q` was not given ([`set_quiet`]);
//! otherwise [`bar`] returns a hidden bar, on which every call is a cheap no-op, so the callers
//! need no second code path and nothing reaches a log file or a pipe. The bars never touch what
//! a flight computes: they are told how far it got, nothing more.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

static QUIET: AtomicBool = AtomicBool::new(false);

/// Turn every progress bar off (`-q`) or back on.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// Whether bars are drawn: stderr is a terminal and not `-q`.
pub fn enabled() -> bool {
    !QUIET.load(Ordering::Relaxed) && std::io::stderr().is_terminal()
}

/// A bar of `len` steps headed `prefix` (e.g. `"sweep"`), redrawn at most 5 times a second;
/// hidden unless [`enabled`].
pub fn bar(len: u64, prefix: &str) -> ProgressBar {
    if !enabled() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr_with_hz(5));
    let style = ProgressStyle::with_template(
        "{prefix} [{bar:32.cyan/blue}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    pb.set_style(style);
    pb.set_prefix(prefix.to_string());
    pb
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quiet_bar_is_hidden_and_counts_nothing_visible() {
        set_quiet(true);
        assert!(!enabled());
        let pb = bar(10, "test");
        assert!(pb.is_hidden());
        pb.inc(3);
        pb.finish_and_clear();
        set_quiet(false);
    }
}
