//! The signals that ask a server process to stop (SIGTERM from a supervisor, SIGINT from Ctrl-C), caught so
//! that `bridgevla serve` can drain ([`crate::ServerHandle::drain`]) and exit 0 instead of dying mid-request.
//!
//! Install them before the server is reachable: from [`TerminationSignals::install`] on, these signals no
//! longer kill the process; [`TerminationSignals::wait`] blocks until one arrives and names it.

/// The installed handlers, on a small runtime of their own (the server's runtime lives on its thread).
pub struct TerminationSignals {
    runtime: tokio::runtime::Runtime,
    #[cfg(unix)]
    term: tokio::signal::unix::Signal,
    #[cfg(unix)]
    int: tokio::signal::unix::Signal,
}

impl TerminationSignals {
    /// Installs the handlers.
    pub fn install() -> std::io::Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        #[cfg(unix)]
        {
            use tokio::signal::unix::{SignalKind, signal};
            // Registering needs the runtime's signal driver.
            let _guard = runtime.enter();
            let term = signal(SignalKind::terminate())?;
            let int = signal(SignalKind::interrupt())?;
            Ok(TerminationSignals { runtime, term, int })
        }
        #[cfg(not(unix))]
        Ok(TerminationSignals { runtime })
    }

    /// Blocks until a termination signal arrives; returns its name.
    pub fn wait(mut self) -> &'static str {
        #[cfg(unix)]
        {
            let (term, int) = (&mut self.term, &mut self.int);
            self.runtime.block_on(async {
                tokio::select! {
                    _ = term.recv() => "SIGTERM",
                    _ = int.recv() => "SIGINT",
                }
            })
        }
        #[cfg(not(unix))]
        {
            let _ = self.runtime.block_on(tokio::signal::ctrl_c());
            "Ctrl-C"
        }
    }
}
