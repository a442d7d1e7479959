//! Progress bars for work that may last more than about a second (sweep, train, demo).

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressFinish, ProgressStyle};

/// A progress bar on stderr for work that may last more than about a second. It is hidden with
/// --json or when stdout or stderr is not a terminal, and appears only once the work has run
/// for 0.8 s, so quick runs print nothing extra. Dropping it clears it.
pub(super) fn progress(len: Option<u64>, msg: &str, json: bool) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(len, ProgressDrawTarget::hidden())
        .with_message(msg.to_string())
        .with_finish(ProgressFinish::AndClear);
    let template = if len.is_some() {
        "{spinner} {msg:28} [{bar:30}] {pos}/{len}  {elapsed}"
    } else {
        "{spinner} {msg}  {elapsed}"
    };
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style.progress_chars("=> "));
    }
    if json || !std::io::stdout().is_terminal() || !std::io::stderr().is_terminal() {
        return bar;
    }
    let weak = bar.downgrade();
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(800));
        if let Some(b) = weak.upgrade() {
            if !b.is_finished() {
                b.set_draw_target(ProgressDrawTarget::stderr());
                b.enable_steady_tick(Duration::from_millis(120));
                if b.is_finished() {
                    b.finish_and_clear();
                }
            }
        }
    });
    bar
}
