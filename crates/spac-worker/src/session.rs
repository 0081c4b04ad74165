//! Who a worker process is to the learner and the league: its random session id and where its
//! sequence numbers start (the keys both deduplicate by).

/// The sequence number of a process's first batch: the wall clock in microseconds (at least 1).
///
/// The learner deduplicates by (session, sequence) and each process has its own session, so
/// this is belt and braces: a later process with the same worker id also starts above
/// everything an earlier one sent (no worker sends a batch per microsecond); the numbers of one
/// process stay consecutive.
pub(crate) fn first_sequence() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX / 2))
        .unwrap_or(0)
        .max(1)
}

/// A fresh session id: 32 hex digits of a 128-bit number from the OS-seeded generator. The
/// learner deduplicates by (session, sequence); nobody else knows this process's session, so
/// no other client can make its batches look like duplicates.
pub(crate) fn new_session() -> String {
    format!("{:032x}", rand::random::<u128>())
}
