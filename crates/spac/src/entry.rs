//! The `spac` program's `main`, as a function: a program of one's own that registers games
//! (`spac_env::def::register`) and then calls [`main`] is spac with those games — every
//! command, `spac train`'s child processes included (they run the same executable, which
//! registers the same games before it parses its arguments). `examples/custom_game.rs` is one.

use clap::Parser;

/// Parses the command line, runs the command and returns the exit code (errors printed).
pub fn main() -> std::process::ExitCode {
    pin_compute_threads();
    // `grpc://HOST:PORT` names an outside environment wherever a game is named.
    spac_bridge::install();
    let cli = crate::cli::Cli::parse();
    if !cli.command.manages_processes() {
        default_sigpipe();
    }
    crate::logging::init(cli.log_format, cli.command.role());
    match crate::dispatch::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // Not `eprintln!`: with stderr closed it would panic over the error.
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
/// candle's CPU matmul reads `RAYON_NUM_THREADS` on every call, and with its default (all cores)
/// small networks on a 2-vCPU machine run up to 20x slower (measured: 3.9 µs vs 87 µs for a
/// batch-1 actor). Each spac role runs its compute on one dedicated thread, so default to one.
fn pin_compute_threads() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: called first thing in `main`, before any other thread exists, so nothing can
        // read the environment concurrently.
        #[allow(unsafe_code)]
        unsafe {
            std::env::set_var("RAYON_NUM_THREADS", "1");
        }
    }
}

/// Rust ignores SIGPIPE, so a write to a closed pipe (`spac league history | head -5`) is an
/// error, and `println!` panics on it. Short-lived commands take the default action instead and
/// end quietly when the reader goes away, as other Unix tools do. Servers and `spac train` /
/// `spac experiment`, which must stop their children and keep their results, keep SIGPIPE
/// ignored and treat a closed stdout as lost output.
fn default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: `signal` with `SIG_DFL` only changes this process's disposition of SIGPIPE; it is
    // called first thing in `main`, before any other thread exists.
    #[allow(unsafe_code)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
