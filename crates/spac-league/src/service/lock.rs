//! One league per database: the exclusive lock of `<db>.lock`.

use crate::LeagueError;

/// Takes the exclusive lock of `<db>.lock` (None for an in-memory database).
pub(super) fn lock_database(db: &std::path::Path) -> Result<Option<std::fs::File>, LeagueError> {
    if db.as_os_str().is_empty() || db == std::path::Path::new(":memory:") {
        return Ok(None);
    }
    let mut name = db.as_os_str().to_owned();
    name.push(".lock");
    let path = std::path::PathBuf::from(name);
    if let Some(dir) = db.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        return Err(LeagueError::InvalidArgument(format!(
            "cannot open the league database {}: the directory {} does not exist",
            db.display(),
            dir.display()
        )));
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| {
            LeagueError::Internal(format!(
                "cannot create the lock file {}: {e}",
                path.display()
            ))
        })?;
    match file.try_lock() {
        Ok(()) => Ok(Some(file)),
        Err(std::fs::TryLockError::WouldBlock) => Err(LeagueError::InvalidArgument(format!(
            "another league is serving {} (it holds {}); stop it, or give this one another --db",
            db.display(),
            path.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(LeagueError::Internal(format!(
            "cannot lock {}: {e}",
            path.display()
        ))),
    }
}
