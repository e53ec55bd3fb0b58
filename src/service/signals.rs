//! Operator signals for `swarmctl run` and `swarmctl demo`: SIGINT (Ctrl-C), SIGTERM (what
//! `systemctl stop` and `docker stop` send) and SIGHUP (the terminal went away) all mean "land
//! the swarm and stop".
//!
//! * The **first** signal of any of the three resolves [`Signals::landing`]: the control loop
//!   lands every flying vehicle (or aborts a start-up), waits for them within
//!   `[mission] land_timeout_s`, the outputs are written and swarmctl exits 1.
//! * A **second** signal while that is under way ends the process at once with exit code
//!   128 + that signal's number (130 SIGINT, 143 SIGTERM, 129 SIGHUP), as a shell reports a
//!   process killed by it. Outputs are not written then. Before it exits, every child registered
//!   with [`watch_child`] (the demo's swarm-sitl) is sent SIGKILL, because `std::process::exit`
//!   runs no destructor (so `kill_on_drop` would not fire).
//!
//! The handlers are installed once, up front ([`Signals::install`]), so a signal during start-up
//! is caught too instead of killing the process with the default action.

use std::future::Future;
use std::sync::Mutex;

use tokio::sync::watch;
use tracing::{error, warn};

/// One of the signals that stop a flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// SIGINT (Ctrl-C).
    Interrupt,
    /// SIGTERM.
    Terminate,
    /// SIGHUP.
    Hangup,
}

impl Stop {
    /// The signal's name, e.g. `SIGTERM`.
    pub fn name(self) -> &'static str {
        match self {
            Stop::Interrupt => "SIGINT",
            Stop::Terminate => "SIGTERM",
            Stop::Hangup => "SIGHUP",
        }
    }

    /// The POSIX signal number.
    pub fn number(self) -> i32 {
        match self {
            Stop::Interrupt => 2,
            Stop::Terminate => 15,
            Stop::Hangup => 1,
        }
    }

    /// The exit code of a process ended by this signal (128 + its number).
    pub fn exit_code(self) -> i32 {
        128 + self.number()
    }
}

/// The installed handlers; cheap to clone.
#[derive(Clone)]
pub struct Signals {
    first: watch::Receiver<Option<Stop>>,
}

impl Signals {
    /// Install the handlers (inside a tokio runtime) and start the task that watches them.
    /// Fails only if the operating system refuses a handler.
    pub fn install() -> std::io::Result<Signals> {
        let (tx, rx) = watch::channel(None);
        let mut next = listen()?;
        tokio::spawn(async move {
            let Some(first) = next.recv().await else {
                return;
            };
            warn!(
                signal = first.name(),
                "landing every flying vehicle; a second signal exits at once"
            );
            tx.send_replace(Some(first));
            if let Some(second) = next.recv().await {
                error!(
                    signal = second.name(),
                    "second signal: exiting now, without landing or outputs"
                );
                kill_children();
                std::process::exit(second.exit_code());
            }
        });
        Ok(Signals { first: rx })
    }

    /// The first signal received so far, if any.
    pub fn received(&self) -> Option<Stop> {
        *self.first.borrow()
    }

    /// Resolves on the first signal (at once if one came already); never if the watcher stopped.
    pub fn landing(&self) -> impl Future<Output = ()> + Send + 'static {
        let mut rx = self.first.clone();
        async move {
            if rx.wait_for(Option::is_some).await.is_err() {
                std::future::pending::<()>().await;
            }
        }
    }
}

/// Every stop signal, in arrival order.
struct Listener {
    rx: tokio::sync::mpsc::UnboundedReceiver<Stop>,
}

impl Listener {
    async fn recv(&mut self) -> Option<Stop> {
        self.rx.recv().await
    }
}

#[cfg(unix)]
fn listen() -> std::io::Result<Listener> {
    use tokio::signal::unix::{signal, SignalKind};
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    for (kind, stop) in [
        (SignalKind::interrupt(), Stop::Interrupt),
        (SignalKind::terminate(), Stop::Terminate),
        (SignalKind::hangup(), Stop::Hangup),
    ] {
        let mut s = signal(kind)?;
        let tx = tx.clone();
        tokio::spawn(async move {
            while s.recv().await.is_some() {
                if tx.send(stop).is_err() {
                    return;
                }
            }
        });
    }
    Ok(Listener { rx })
}

#[cfg(not(unix))]
fn listen() -> std::io::Result<Listener> {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    tokio::spawn(async move {
        while tokio::signal::ctrl_c().await.is_ok() {
            if tx.send(Stop::Interrupt).is_err() {
                return;
            }
        }
    });
    Ok(Listener { rx })
}

/// Children to kill before an immediate exit (process ids).
static CHILDREN: Mutex<Vec<u32>> = Mutex::new(Vec::new());

/// Keeps `pid` on the list of children killed by a second signal while it lives.
pub struct ChildGuard(u32);

/// Register a child process to be killed if a second signal ends swarmctl at once.
pub fn watch_child(pid: u32) -> ChildGuard {
    if let Ok(mut c) = CHILDREN.lock() {
        c.push(pid);
    }
    ChildGuard(pid)
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(mut c) = CHILDREN.lock() {
            c.retain(|&p| p != self.0);
        }
    }
}

/// SIGKILL every registered child (no-op where there is no `kill`).
fn kill_children() {
    let pids = CHILDREN.lock().map(|c| c.clone()).unwrap_or_default();
    for pid in pids {
        #[cfg(unix)]
        if let Ok(pid) = libc::pid_t::try_from(pid) {
            // SAFETY: kill(2) has no memory effects; a stale pid at worst fails with ESRCH.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
            }
        }
        #[cfg(not(unix))]
        let _ = pid;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_are_128_plus_the_signal_number() {
        assert_eq!(Stop::Interrupt.exit_code(), 130);
        assert_eq!(Stop::Terminate.exit_code(), 143);
        assert_eq!(Stop::Hangup.exit_code(), 129);
    }

    #[test]
    fn a_guard_registers_its_child_while_it_lives() {
        let g = watch_child(4_000_000_001);
        assert!(CHILDREN.lock().unwrap().contains(&4_000_000_001));
        drop(g);
        assert!(!CHILDREN.lock().unwrap().contains(&4_000_000_001));
    }
}
