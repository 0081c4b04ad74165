//! Logs: `tracing` events on standard error, as text or as one JSON object per line
//! (`--log-format json` / `SPAC_LOG_FORMAT=json`), filtered by `SPAC_LOG` (default `info`).
//!
//! Every line carries the process's context: its role (`train`, `league`, `learner`, `worker`,
//! ...), and once the role has resolved its config, the run id and the worker id. A process
//! runs one role, so the context is process-wide ([`set_context`]) rather than a span, which
//! would not follow the work onto the stepping and training threads. JSON lines look like
//! `{"role":"worker","run":"r1","worker":"w-0","timestamp":…,"level":"INFO","fields":{…},"target":…}`;
//! text lines start with `[worker run=r1 worker=w-0]`.

use std::sync::RwLock;

use tracing::{Event, Subscriber};
use tracing_subscriber::fmt::FmtContext;
use tracing_subscriber::fmt::format::{self, FormatEvent, FormatFields, Writer};
use tracing_subscriber::registry::LookupSpan;

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines (coloured on a terminal).
    #[default]
    Text,
    /// One JSON object per line (for log collectors).
    Json,
}

impl LogFormat {
    /// The `SPAC_LOG_FORMAT` value that selects this format.
    pub fn as_str(self) -> &'static str {
        match self {
            LogFormat::Text => "text",
            LogFormat::Json => "json",
        }
    }
}

#[derive(Debug, Default, Clone)]
struct Context {
    role: String,
    run: String,
    worker: String,
}

static CONTEXT: RwLock<Context> = RwLock::new(Context {
    role: String::new(),
    run: String::new(),
    worker: String::new(),
});

/// Sets the fields every later line carries (empty strings leave a field unchanged).
pub fn set_context(role: &str, run: &str, worker: &str) {
    if let Ok(mut guard) = CONTEXT.write() {
        let c = &mut *guard;
        for (dst, src) in [
            (&mut c.role, role),
            (&mut c.run, run),
            (&mut c.worker, worker),
        ] {
            if !src.is_empty() {
                *dst = src.to_string();
            }
        }
    }
}

fn context() -> Context {
    CONTEXT.read().map(|c| c.clone()).unwrap_or_default()
}

static FORMAT: RwLock<LogFormat> = RwLock::new(LogFormat::Text);

/// The format [`init`] installed (what `spac train` passes on to its child processes).
pub fn format() -> LogFormat {
    FORMAT.read().map(|f| *f).unwrap_or_default()
}

/// Installs the global subscriber for `role`.
pub fn init(format: LogFormat, role: &str) {
    set_context(role, "", "");
    if let Ok(mut f) = FORMAT.write() {
        *f = format;
    }
    // Client commands answer on stdout and log only warnings unless asked (`SPAC_LOG=info`);
    // servers, `train` and `experiment` log progress at info. The services `experiment
    // --service` and `bench e2e` run in process log only warnings (every replacement and
    // worker would be a line).
    let default = match role {
        "pk" | "eval" | "league-client" | "render" | "plot" | "games" => "warn",
        "experiment" | "bench" => "info,spac_league=warn,spac_learner=warn,spac_worker=warn",
        _ => "info",
    };
    let filter =
        tracing_subscriber::EnvFilter::try_from_env("SPAC_LOG").unwrap_or_else(|_| default.into());
    let ansi = format == LogFormat::Text && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // A closed stderr loses the log lines; reporting that would be another write to it.
        .log_internal_errors(false)
        .with_ansi(ansi);
    let _ = match format {
        LogFormat::Text => builder
            .event_format(WithContext {
                inner: format::Format::default().with_ansi(ansi),
                json: false,
            })
            .try_init(),
        LogFormat::Json => builder
            .fmt_fields(format::JsonFields::new())
            .event_format(WithContext {
                inner: format::Format::default().json(),
                json: true,
            })
            .try_init(),
    };
}

/// An event format that puts the process context in front of `inner`'s output.
struct WithContext<F> {
    inner: F,
    json: bool,
}

impl<S, N, F> FormatEvent<S, N> for WithContext<F>
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
    F: FormatEvent<S, N>,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        let c = context();
        if !self.json {
            write!(writer, "[{}", c.role)?;
            if !c.run.is_empty() {
                write!(writer, " run={}", c.run)?;
            }
            if !c.worker.is_empty() {
                write!(writer, " worker={}", c.worker)?;
            }
            writer.write_str("] ")?;
            return self.inner.format_event(ctx, writer, event);
        }
        let mut line = String::with_capacity(256);
        self.inner
            .format_event(ctx, Writer::new(&mut line), event)?;
        let body = line.strip_prefix('{').ok_or(std::fmt::Error)?;
        let quote = |s: &str| serde_json::to_string(s).map_err(|_| std::fmt::Error);
        write!(writer, "{{\"role\":{}", quote(&c.role)?)?;
        if !c.run.is_empty() {
            write!(writer, ",\"run\":{}", quote(&c.run)?)?;
        }
        if !c.worker.is_empty() {
            write!(writer, ",\"worker\":{}", quote(&c.worker)?)?;
        }
        if !body.starts_with('}') {
            writer.write_char(',')?;
        }
        writer.write_str(body)
    }
}

#[cfg(test)]
mod tests {
    use std::io::Write;
    use std::sync::{Arc, Mutex};

    use super::*;

    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);

    impl Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn capture(json: bool) -> String {
        let buf = Buf::default();
        let writer = buf.clone();
        let builder = tracing_subscriber::fmt()
            .with_writer(move || writer.clone())
            .with_ansi(false);
        let emit = || tracing::info!(answer = 42, "hello \"quoted\"");
        if json {
            let sub = builder
                .fmt_fields(format::JsonFields::new())
                .event_format(WithContext {
                    inner: format::Format::default().json(),
                    json: true,
                })
                .finish();
            tracing::subscriber::with_default(sub, emit);
        } else {
            let sub = builder
                .event_format(WithContext {
                    inner: format::Format::default().with_ansi(false),
                    json: false,
                })
                .finish();
            tracing::subscriber::with_default(sub, emit);
        }
        String::from_utf8(buf.0.lock().unwrap().clone()).unwrap()
    }

    #[test]
    fn every_line_carries_the_context_in_both_formats() {
        set_context("worker", "run \"1\"", "w-0");
        let line = capture(true);
        let v: serde_json::Value = serde_json::from_str(line.trim()).expect(&line);
        assert_eq!(v["role"], "worker");
        assert_eq!(v["run"], "run \"1\"");
        assert_eq!(v["worker"], "w-0");
        assert_eq!(v["fields"]["message"], "hello \"quoted\"");
        assert_eq!(v["fields"]["answer"], 42);
        assert_eq!(v["level"], "INFO");
        let text = capture(false);
        assert!(
            text.starts_with("[worker run=run \"1\" worker=w-0] "),
            "{text}"
        );
        assert!(
            text.contains("hello") && text.contains("answer=42"),
            "{text}"
        );
    }
}
