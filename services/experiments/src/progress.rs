//! Progress of long work (Monte Carlo, sweeps, the paper, soaks, latency runs): indicatif's
//! bar on a terminal; anywhere else (a log file, CI, a systemd journal), where indicatif
//! draws nothing, one plain line at most every [`LOG_EVERY`], so a campaign's log still
//! says how far it is and how long it has to go.

use indicatif::{ProgressBar, ProgressDrawTarget, TermLike};
use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The interval between progress lines when stderr is not a terminal.
pub const LOG_EVERY: Duration = Duration::from_secs(10);

/// A progress bar of `len` steps drawn where it can be seen.
pub fn bar(len: u64) -> ProgressBar {
    ProgressBar::with_draw_target(Some(len), target())
}

/// Where progress goes: the terminal, or a throttled line log on stderr.
pub fn target() -> ProgressDrawTarget {
    if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::term_like_with_hz(Box::new(LineLog::new(LOG_EVERY)), 1)
    }
}

/// A [`TermLike`] that writes each drawn line as a log line, at most one per `every`.
#[derive(Debug)]
struct LineLog {
    every: Duration,
    last: Mutex<Option<Instant>>,
}

impl LineLog {
    fn new(every: Duration) -> LineLog {
        LineLog {
            every,
            last: Mutex::new(None),
        }
    }

    /// Whether a line drawn now is written (and if so, it is the latest).
    fn due(&self) -> bool {
        let mut last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        if last.is_some_and(|t| now.duration_since(t) < self.every) {
            return false;
        }
        *last = Some(now);
        true
    }
}

impl TermLike for LineLog {
    fn width(&self) -> u16 {
        160
    }
    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        self.write_str(s)
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        let s = s.trim_end();
        if s.is_empty() || !self.due() {
            return Ok(());
        }
        writeln!(std::io::stderr().lock(), "{s}")
    }
    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_log_writes_the_first_line_then_waits_its_interval() {
        let l = LineLog::new(Duration::from_secs(3600));
        assert!(l.due());
        assert!(!l.due());
        let l = LineLog::new(Duration::ZERO);
        assert!(l.due() && l.due());
    }
}
