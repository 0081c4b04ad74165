//! What the training thread is asked to do ([`Work`], sent by the gRPC handlers and the league
//! task over one bounded queue) and how it took a batch ([`Ingested`]).

use tokio::sync::oneshot;

use spac_core::Transitions;
use spac_proto::v1;

use crate::LearnerError;

/// What the training thread is asked to do.
#[derive(Debug)]
pub(crate) enum Work {
    /// Ingest a validated batch; the reply says whether it was new.
    Batch {
        batch: Box<Transitions>,
        reply: oneshot::Sender<Result<Ingested, LearnerError>>,
    },
    /// Apply a league replacement.
    Replace(v1::ReplacementEvent),
    /// Final checkpoint, then exit.
    Stop,
}

/// How a batch was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Ingested {
    /// New data, trained on.
    New,
    /// Seen before (a retry); not ingested again.
    Duplicate,
}
