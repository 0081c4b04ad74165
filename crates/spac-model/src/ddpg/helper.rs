//! A persistent helper thread that takes one job off the calling thread, without waiting for a
//! thread that is not running: if the helper has not started the job by the time the caller is
//! done with its own share, the caller runs the job itself.
//!
//! On a machine whose other core is busy, a plain two-thread split (rayon, scoped threads) stalls
//! for a scheduler time slice whenever the second thread is not scheduled; here the job is
//! claimed by whichever thread gets to it first, so the worst case is the serial time.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::mpsc::{Sender, channel};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;

type Work = Box<dyn FnOnce() + Send>;

/// One offloaded job and its result.
enum State<B> {
    Pending(Box<dyn FnOnce() -> B + Send>),
    Running,
    Done(std::thread::Result<B>),
    Taken,
}

struct Slot<B> {
    state: Mutex<State<B>>,
    done: Condvar,
}

impl<B> Slot<B> {
    /// Runs the job if nobody has claimed it yet (helper side).
    fn run_if_pending(&self) {
        let job = {
            let mut st = self.state.lock().unwrap_or_else(PoisonError::into_inner);
            match std::mem::replace(&mut *st, State::Running) {
                State::Pending(job) => job,
                other => {
                    *st = other;
                    return;
                }
            }
        };
        let out = catch_unwind(AssertUnwindSafe(job));
        *self.state.lock().unwrap_or_else(PoisonError::into_inner) = State::Done(out);
        self.done.notify_all();
    }

    /// The job's result: runs it here if the helper has not started it, else waits for it.
    fn claim_or_wait(&self) -> B {
        let mut st = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        loop {
            match std::mem::replace(&mut *st, State::Taken) {
                State::Pending(job) => {
                    drop(st);
                    return job();
                }
                State::Done(out) => return out.unwrap_or_else(|p| resume_unwind(p)),
                State::Running => {
                    *st = State::Running;
                    st = self.done.wait(st).unwrap_or_else(PoisonError::into_inner);
                }
                State::Taken => unreachable!("an offloaded job's result is taken once"),
            }
        }
    }
}

/// A helper thread, started on first use and stopped when dropped.
#[derive(Default)]
pub(crate) struct Helper {
    worker: Option<(Sender<Work>, JoinHandle<()>)>,
}

impl std::fmt::Debug for Helper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Helper")
            .field("started", &self.worker.is_some())
            .finish()
    }
}

impl Helper {
    /// Runs `offload` on the helper thread (or here, if the helper does not get to it first)
    /// while `here` runs on the calling thread; returns both results.
    pub(crate) fn run_both<A, B: Send + 'static>(
        &mut self,
        offload: impl FnOnce() -> B + Send + 'static,
        here: impl FnOnce() -> A,
    ) -> (A, B) {
        let slot = Arc::new(Slot {
            state: Mutex::new(State::Pending(Box::new(offload))),
            done: Condvar::new(),
        });
        let posted = Arc::clone(&slot);
        if let Some((tx, _)) = self.start() {
            // If the helper is gone the job stays pending and runs here below.
            let _ = tx.send(Box::new(move || posted.run_if_pending()));
        }
        let a = here();
        (a, slot.claim_or_wait())
    }

    fn start(&mut self) -> Option<&(Sender<Work>, JoinHandle<()>)> {
        if self.worker.is_none() {
            let (tx, rx) = channel::<Work>();
            let handle = std::thread::Builder::new()
                .name("spac-ddpg-helper".into())
                .spawn(move || {
                    while let Ok(work) = rx.recv() {
                        work();
                    }
                })
                .ok()?;
            self.worker = Some((tx, handle));
        }
        self.worker.as_ref()
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        if let Some((tx, handle)) = self.worker.take() {
            drop(tx);
            let _ = handle.join();
        }
    }
}
