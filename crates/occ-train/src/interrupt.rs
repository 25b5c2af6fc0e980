//! Preemption: SIGTERM (what a cluster scheduler sends before it preempts a job) and SIGINT
//! (Ctrl-C) ask a long command to stop at its next safe point instead of dying mid-write.
//!
//! - [`install`] registers the handlers (the CLI does it for `train`, `predict` and `stream`).
//!   The first signal only sets a flag; [`requested`] reads it.
//! - Training checks it at every step boundary: it writes a checkpoint of the step it finished
//!   and returns with [`crate::StopReason::Interrupted`]; `predict` stops after the window it is
//!   writing, keeping the finished ones for `--resume`.
//! - A second signal ends the process at once with the shell's status for that signal
//!   (128 + signal number: 143 for SIGTERM, 130 for SIGINT). Every file is written through
//!   `occ_data::atomic` (temporary file, then rename), so even then only complete checkpoints
//!   and prediction files stand; the next start removes the killed writer's temporaries.
//!
//! The command then exits with [`EXIT_INTERRUPTED`], distinct from success (0) and from every
//! error (2), so a job script can tell "requeue me" from "I failed".

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use signal_hook::consts::signal::{SIGINT, SIGTERM};

/// The exit status of a command that stopped on SIGTERM or SIGINT after saving its state:
/// 75, `EX_TEMPFAIL` of sysexits.h ("temporary failure, the user is invited to retry").
pub const EXIT_INTERRUPTED: u8 = 75;

struct Flags {
    /// Set by the first signal; arms the immediate exit on the second.
    any: Arc<AtomicBool>,
    /// The number of the last signal received (0 = none).
    which: Arc<AtomicUsize>,
}

static FLAGS: OnceLock<Flags> = OnceLock::new();

/// Registers the SIGTERM and SIGINT handlers described in the module docs. Calling it again
/// does nothing.
///
/// # Errors
/// When the operating system refuses a handler.
pub fn install() -> std::io::Result<()> {
    if FLAGS.get().is_some() {
        return Ok(());
    }
    let flags = Flags {
        any: Arc::new(AtomicBool::new(false)),
        which: Arc::new(AtomicUsize::new(0)),
    };
    for signal in [SIGTERM, SIGINT] {
        // the shutdown goes first: it fires only once the flag below was set by an earlier
        // signal (signal-hook runs the actions of one signal in registration order)
        signal_hook::flag::register_conditional_shutdown(
            signal,
            128 + signal,
            Arc::clone(&flags.any),
        )?;
        signal_hook::flag::register(signal, Arc::clone(&flags.any))?;
        signal_hook::flag::register_usize(signal, Arc::clone(&flags.which), signal as usize)?;
    }
    let _ = FLAGS.set(flags);
    Ok(())
}

/// The signal that asked this process to stop (`"SIGTERM"` or `"SIGINT"`), if one arrived
/// since [`install`]. Always `None` without [`install`].
pub fn requested() -> Option<&'static str> {
    let flags = FLAGS.get()?;
    if !flags.any.load(Ordering::SeqCst) {
        return None;
    }
    Some(match flags.which.load(Ordering::SeqCst) as i32 {
        SIGINT => "SIGINT",
        _ => "SIGTERM",
    })
}
