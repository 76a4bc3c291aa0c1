//! Progress bars on stderr (indicatif) for the pipeline's [`Progress`] reports. On a terminal,
//! a task is a bar and its status the bar's message; otherwise (logs, CI) nothing is drawn and
//! each status is printed as a line. Kept lines go to stderr either way.

use std::io::IsTerminal;
use std::sync::Mutex;

use clipgrasp_pipeline::Progress;
use indicatif::{ProgressBar, ProgressStyle};

/// Draws the current task's bar.
pub struct Bars {
    bar: Mutex<Option<ProgressBar>>,
    tty: bool,
}

impl Bars {
    pub fn new() -> Self {
        Self {
            bar: Mutex::new(None),
            tty: std::io::stderr().is_terminal(),
        }
    }

    fn with(&self, f: impl FnOnce(&ProgressBar)) {
        if let Some(b) = self.bar.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            f(b);
        }
    }
}

impl Progress for Bars {
    fn begin(&self, _task: &str, total: u64, unit: &str) {
        let template = if unit == "‰" {
            // Schedule progress of a training run: the status says the rest.
            "{spinner} [{elapsed_precise}] {bar:30} {msg}".to_string()
        } else {
            format!("{{bar:40}} {{pos}}/{{len}} {unit} [{{elapsed_precise}} < {{eta_precise}}, {{per_sec}}] {{msg}}")
        };
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(&template)
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        if let Some(old) = self
            .bar
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .replace(bar)
        {
            old.finish_and_clear();
        }
    }

    fn set_position(&self, done: u64) {
        self.with(|b| b.set_position(done));
    }

    fn advance(&self, n: u64) {
        self.with(|b| b.inc(n));
    }

    fn status(&self, text: &str) {
        if self.tty {
            let t = text.to_string();
            self.with(|b| b.set_message(t));
        } else {
            eprintln!("{text}");
        }
    }

    fn log(&self, line: &str) {
        match self.bar.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            Some(b) => b.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }

    fn end(&self) {
        if let Some(b) = self.bar.lock().unwrap_or_else(|e| e.into_inner()).take() {
            b.finish_and_clear();
        }
    }
}
