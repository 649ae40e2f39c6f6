//! Progress of long jobs (the TURB record's generation, `reproduce`'s grid)
//! on stderr: an indicatif bar with an ETA on a terminal, and otherwise (a
//! log, CI) a plain line at the start, every few seconds, and at the end, so
//! a job that takes minutes is never silent.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use rlflow_core::flow::turb::GenProgress;

/// The unit a record's generation counts in ([`GenProgress`]: frame
/// intervals of simulated time).
pub const RECORD_UNIT: &str = "frame intervals";

/// Seconds between two lines when stderr is not a terminal.
pub const LINE_EVERY: Duration = Duration::from_secs(5);

/// One long job's progress, in `unit`s (frames, episodes).
#[derive(Debug)]
pub struct Progress {
    label: String,
    unit: &'static str,
    terminal: bool,
    /// Made on the first known total, so a job that turns out to have
    /// nothing to do draws nothing.
    bar: Option<ProgressBar>,
    started: Instant,
    last_line: Option<Instant>,
    done: u64,
    total: u64,
    finished: bool,
}

impl Progress {
    /// A bar when stderr is a terminal, lines otherwise.
    pub fn new(label: impl Into<String>, unit: &'static str, total: u64) -> Self {
        Self::with_terminal(label, unit, total, std::io::stderr().is_terminal())
    }

    pub fn with_terminal(label: impl Into<String>, unit: &'static str, total: u64, terminal: bool) -> Self {
        let mut p = Self {
            label: label.into(),
            unit,
            terminal,
            bar: None,
            started: Instant::now(),
            last_line: None,
            done: 0,
            total: 0,
            finished: false,
        };
        if total > 0 {
            p.set_total(total);
        }
        p
    }

    pub fn set_total(&mut self, total: u64) {
        self.total = total;
        if let Some(b) = &self.bar {
            b.set_length(total);
        } else if self.terminal && total > 0 {
            let b = ProgressBar::new(total);
            b.set_style(
                ProgressStyle::with_template("{prefix} [{bar:40}] {percent:>3}% {pos}/{len} {msg} (ETA {eta})")
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            b.set_prefix(self.label.clone());
            b.set_message(self.unit);
            self.bar = Some(b);
        }
    }

    /// `done` units of the total are done.
    pub fn set(&mut self, done: u64) {
        self.done = done;
        if let Some(b) = &self.bar {
            b.set_position(self.done);
            return;
        }
        let due = self.last_line.is_none_or(|t| t.elapsed() >= LINE_EVERY);
        if due && self.done < self.total {
            self.line();
        }
    }

    /// A line for the log, above the bar.
    pub fn log(&self, line: &str) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }

    /// The end: the bar completes; in line mode, a last line.
    pub fn finish(&mut self) {
        if self.finished {
            return;
        }
        self.finished = true;
        self.done = self.total;
        match &self.bar {
            Some(b) => b.finish(),
            None => self.line(),
        }
    }

    fn line(&mut self) {
        self.last_line = Some(Instant::now());
        let elapsed = self.started.elapsed().as_secs_f64();
        let pct = if self.total > 0 { 100.0 * self.done as f64 / self.total as f64 } else { 0.0 };
        let eta = if self.done > 0 && self.done < self.total {
            let left = elapsed / self.done as f64 * (self.total - self.done) as f64;
            format!(", ETA {}", human(left))
        } else {
            String::new()
        };
        eprintln!(
            "{}: {pct:.0}% ({}/{} {}), {} elapsed{eta}",
            self.label,
            self.done,
            self.total,
            self.unit,
            human(elapsed)
        );
    }

    /// A callback for the core's TURB generation.
    pub fn turb(&mut self) -> impl FnMut(&GenProgress) + '_ {
        move |p: &GenProgress| {
            if let Some(line) = p.line {
                self.log(line);
            }
            if p.total > 0 {
                if p.total as u64 != self.total {
                    self.set_total(p.total as u64);
                }
                self.set(p.done as u64);
                if p.done == p.total {
                    self.finish();
                }
            }
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(b) = self.bar.as_ref().filter(|b| !b.is_finished()) {
            b.abandon();
        }
    }
}

/// `42 s`, `3 min 5 s`, `1 h 2 min`.
fn human(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{} min {} s", s / 60, s % 60),
        _ => format!("{} h {} min", s / 3600, s % 3600 / 60),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_as_a_person_says_them() {
        assert_eq!((human(42.4), human(185.0), human(3720.0)), ("42 s".into(), "3 min 5 s".into(), "1 h 2 min".into()));
    }

    #[test]
    fn line_mode_finishes_once() {
        let mut p = Progress::with_terminal("x", "frames", 10, false);
        p.set(3);
        p.finish();
        p.finish();
        assert!(p.finished && p.done == 10);
    }
}
