//! Independent jobs (the trainings of a run: methods times seeds) side by side, each on a thread
//! pool of its own.
//!
//! One training does not keep both cores of a 2-core machine busy (the rulebooks, the small
//! late layers and the batch preparation split poorly): on the default run's frames, 232 steps
//! took 142 s alone on both cores, and two trainings side by side, one core each, 239 and 247 s,
//! 1.15x the throughput of one after the other. A training gives the same bits on any number of
//! threads (its kernels partition the work, they do not reorder sums) and beside any other
//! (`ufo::nn::seeded`), so nothing but the wall time depends on how the jobs are spread.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::{Context, Result};

/// How `jobs` independent jobs share `threads` threads: `workers` jobs at once, each on a pool
/// of `threads_each` (at least one; the whole machine for a single job).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    pub workers: usize,
    pub threads_each: usize,
}

impl Plan {
    pub fn new(jobs: usize, threads: usize) -> Plan {
        let threads = threads.max(1);
        let workers = jobs.clamp(1, threads);
        Plan {
            workers,
            threads_each: (threads / workers).max(1),
        }
    }
}

/// Runs `job(0..jobs)`, [`Plan::new`]`(jobs, rayon's thread count)` at a time, each call inside
/// a rayon pool of its plan's size (whatever it parallelises stays on that pool). Returns the
/// results in job order; on an error no further job starts and the first failed job's error
/// (in job order) is returned once the running ones have finished.
pub fn run_each<T: Send>(jobs: usize, job: impl Fn(usize) -> Result<T> + Sync) -> Result<Vec<T>> {
    let plan = Plan::new(jobs, rayon::current_num_threads());
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Result<T>>>> = Mutex::new((0..jobs).map(|_| None).collect());
    std::thread::scope(|s| -> Result<()> {
        let mut handles = Vec::new();
        for w in 0..plan.workers {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(plan.threads_each)
                .thread_name(move |t| format!("worker-{w}-{t}"))
                .build()
                .context("building a worker's thread pool")?;
            let (next, failed, results, job) = (&next, &failed, &results, &job);
            handles.push(s.spawn(move || {
                pool.install(|| {
                    while !failed.load(Ordering::SeqCst) {
                        let k = next.fetch_add(1, Ordering::SeqCst);
                        if k >= jobs {
                            break;
                        }
                        let r = job(k);
                        if r.is_err() {
                            failed.store(true, Ordering::SeqCst);
                        }
                        results.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(r);
                    }
                })
            }));
        }
        for h in handles {
            if let Err(panic) = h.join() {
                std::panic::resume_unwind(panic);
            }
        }
        Ok(())
    })?;
    let mut results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    if let Some(Some(Err(e))) = results.iter_mut().find(|r| matches!(r, Some(Err(_)))).map(Option::take) {
        return Err(e);
    }
    // No job failed, so every one ran.
    results
        .into_iter()
        .enumerate()
        .map(|(k, r)| r.unwrap_or_else(|| Err(anyhow::anyhow!("job {k} did not run"))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plan_spreads_jobs_over_the_threads() {
        assert_eq!(
            Plan::new(6, 2),
            Plan {
                workers: 2,
                threads_each: 1
            }
        );
        assert_eq!(
            Plan::new(1, 2),
            Plan {
                workers: 1,
                threads_each: 2
            }
        );
        assert_eq!(
            Plan::new(6, 16),
            Plan {
                workers: 6,
                threads_each: 2
            }
        );
        assert_eq!(
            Plan::new(3, 1),
            Plan {
                workers: 1,
                threads_each: 1
            }
        );
        assert_eq!(
            Plan::new(0, 4),
            Plan {
                workers: 1,
                threads_each: 4
            }
        );
    }

    #[test]
    fn jobs_run_on_pools_of_their_plan_and_come_back_in_order() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("pool");
        let out = pool
            .install(|| run_each(5, |k| Ok((k * k, rayon::current_num_threads()))))
            .expect("jobs");
        assert_eq!(out.iter().map(|r| r.0).collect::<Vec<_>>(), [0, 1, 4, 9, 16]);
        assert!(out.iter().all(|r| r.1 == 1), "two workers of one thread each: {out:?}");
        let single = pool
            .install(|| run_each(1, |_| Ok(rayon::current_num_threads())))
            .expect("job");
        assert_eq!(single, [2], "a single job gets both threads");
    }

    #[test]
    fn the_first_failure_is_the_error() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        let err = pool
            .install(|| {
                run_each(4, |k| {
                    anyhow::ensure!(k != 1, "job {k} broke");
                    Ok(k)
                })
            })
            .expect_err("job 1 fails");
        assert_eq!(err.to_string(), "job 1 broke");
    }
}
