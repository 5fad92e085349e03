//! Thread control: every heavy entry point takes an optional thread count instead of relying
//! on a global setting.

/// Errors building a thread pool.
#[derive(Debug, thiserror::Error)]
#[error("could not start {threads} worker threads: {source}")]
pub struct ThreadsError {
    threads: usize,
    source: rayon::ThreadPoolBuildError,
}

/// Run `work` on `threads` worker threads (`None` or 0: rayon's global pool, one per core).
pub fn run_with_threads<T: Send>(
    threads: Option<usize>,
    work: impl FnOnce() -> T + Send,
) -> Result<T, ThreadsError> {
    match threads {
        None | Some(0) => Ok(work()),
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|source| ThreadsError { threads: n, source })?;
            Ok(pool.install(work))
        }
    }
}
