//! What a long phase shows: a progress bar or spinner on a terminal ([`train_bar`], [`Phase`]), and off
//! one (a log file, CI), where the bars draw nothing, a plain [`StatusLine`] every 30 s
//! (`BRIDGEVLA_STATUS_SECS` to change it) on stderr with the phase, position, the bar's message (loss,
//! rate) and the time left:
//!
//! ```
//! use std::time::Duration;
//! use bridgevla_pipeline::progress::line;
//! let bar = indicatif::ProgressBar::hidden();
//! bar.set_length(300);
//! bar.set_position(120);
//! bar.set_message("loss 0.1234");
//! let l = line("stage2_cotrain", &bar, Duration::from_secs(65));
//! assert!(l.starts_with("[status] stage2_cotrain: step 120/300 loss 0.1234 (0:01:05 elapsed, "), "{l}");
//! ```

use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// The bar every training run shows: step, per-component losses, samples/s and ETA.
pub fn train_bar(name: &str) -> ProgressBar {
    let style = ProgressStyle::with_template(&format!(
        "{name} [{{bar:25}}] {{pos}}/{{len}} {{msg}} (ETA {{eta}})"
    ))
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    ProgressBar::new(0).with_style(style)
}

/// A phase's bar (a spinner unless made with [`Phase::bar`]), and its plain status line off a terminal;
/// both stop when it is dropped.
pub struct Phase {
    bar: ProgressBar,
    _status: StatusLine,
}

impl Phase {
    /// A ticking spinner drawn from `template` (indicatif's), for work without a known length.
    pub fn spinner(phase: &str, template: &str) -> Self {
        let bar = ProgressBar::new_spinner().with_style(
            ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        bar.enable_steady_tick(Duration::from_millis(200));
        Self::bar(phase, bar)
    }

    /// `bar`, whose length and position the work sets.
    pub fn bar(phase: &str, bar: ProgressBar) -> Self {
        Phase {
            _status: StatusLine::start(&bar, phase),
            bar,
        }
    }

    pub fn progress(&self) -> &ProgressBar {
        &self.bar
    }

    /// Shows `done` of `total` units of work, with `message` after them.
    pub fn show(&self, done: usize, total: usize, message: String) {
        self.bar.set_length(total as u64);
        self.bar.set_position(done as u64);
        self.bar.set_message(message);
    }

    pub fn finish_and_clear(&self) {
        self.bar.finish_and_clear();
    }
}

/// Prints `bar`'s state periodically while alive; does nothing on a terminal.
pub struct StatusLine {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

fn period() -> Duration {
    let secs = std::env::var("BRIDGEVLA_STATUS_SECS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| *s > 0.0)
        .unwrap_or(30.0);
    Duration::from_secs_f64(secs)
}

fn clock(d: Duration) -> String {
    let s = d.as_secs();
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// One status line: `[status] PHASE: POS/LEN MSG (ELAPSED elapsed, ETA left)`.
pub fn line(phase: &str, bar: &ProgressBar, elapsed: Duration) -> String {
    let mut s = format!("[status] {phase}:");
    match bar.length() {
        Some(len) if len > 0 => s.push_str(&format!(" step {}/{len}", bar.position())),
        _ => {}
    }
    let msg = bar.message();
    if !msg.is_empty() {
        s.push_str(&format!(" {msg}"));
    }
    s.push_str(&format!(" ({} elapsed", clock(elapsed)));
    if bar.length().is_some_and(|l| l > 0 && bar.position() > 0) {
        s.push_str(&format!(", {} left", clock(bar.eta())));
    }
    s.push(')');
    s
}

impl StatusLine {
    pub fn start(bar: &ProgressBar, phase: impl Into<String>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        if std::io::stderr().is_terminal() {
            return StatusLine { stop, handle: None };
        }
        let (bar, phase, flag, every) = (bar.clone(), phase.into(), stop.clone(), period());
        let handle = std::thread::Builder::new()
            .name("bridgevla-status".into())
            .spawn(move || {
                let started = Instant::now();
                let mut next = every;
                while !flag.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(100).min(every));
                    if started.elapsed() >= next {
                        eprintln!("{}", line(&phase, &bar, started.elapsed()));
                        next += every;
                    }
                }
            })
            .ok();
        StatusLine { stop, handle }
    }
}

impl Drop for StatusLine {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_names_the_phase_position_message_and_time_left() {
        let bar = ProgressBar::hidden();
        bar.set_length(300);
        bar.set_position(120);
        bar.set_message("loss 0.1234");
        let l = line("stage2_cotrain", &bar, Duration::from_secs(3725));
        assert!(
            l.starts_with("[status] stage2_cotrain: step 120/300 loss 0.1234 (1:02:05 elapsed"),
            "{l}"
        );
        assert!(l.contains(" left)"), "{l}");
        let spinner = ProgressBar::hidden();
        let l = line("collect", &spinner, Duration::from_secs(5));
        assert_eq!(l, "[status] collect: (0:00:05 elapsed)");
    }
}
