//! Many runs at once: a set of cases, each into its own directory, on the
//! available cores, for sweeps and the paper's suite.
//!
//! Every run goes through [`crate::driver`] (checkpoints, outputs, lock).
//! A run whose directory holds its finished outputs, written by this build
//! for this resolved case, is not run again; an interrupted one resumes from
//! its checkpoint. A failing run does not stop the others. Runs are
//! independent, so their outputs are the same whatever the number of jobs
//! (only the wall times differ: `wall_seconds` and its split).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use crate::case::Case;
use crate::driver::{self, Options, Quiet};
use crate::output::{CHECKPOINT_FILE, resolved_text};
use crate::simulation::{CHECKPOINT_VERSION, Stop};

/// One run of a set.
#[derive(Clone, Debug)]
pub struct Job {
    pub name: String,
    pub case: Case,
    pub dir: PathBuf,
}

/// What became of a job.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    /// Its finished outputs were already there (same case, same build).
    Unchanged,
    Finished,
    Interrupted,
    /// The run failed (diverged) or could not be carried out.
    Failed(String),
}

/// A job and its outcome.
#[derive(Clone, Debug)]
pub struct JobResult {
    pub name: String,
    pub dir: PathBuf,
    pub status: Status,
}

/// Whether `dir` holds the finished outputs of `case` from this build.
pub fn is_complete(dir: &Path, case: &Case) -> bool {
    let summary = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let Some(s) = summary else { return false };
    let resolved = std::fs::read_to_string(dir.join("case.resolved.toml")).ok();
    s["status"] == "finished"
        && s["version"] == CHECKPOINT_VERSION
        && resolved.as_deref() == Some(resolved_text(case).as_str())
        && dir.join("timeseries.csv").is_file()
        && dir.join("profiles.csv").is_file()
}

/// The `summary.json` of a job's directory, if it was written by this
/// build for the job's case (a summary left by another build or another
/// case, e.g. where a run could not start, is not the job's).
pub fn summary_of(job: &Job) -> Option<serde_json::Value> {
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(job.dir.join("summary.json")).ok()?).ok()?;
    let resolved = std::fs::read_to_string(job.dir.join("case.resolved.toml")).ok()?;
    (s["version"] == CHECKPOINT_VERSION && resolved == resolved_text(&job.case)).then_some(s)
}

/// Whether `dir` holds an unfinished checkpoint of `case` from this build.
fn is_resumable(dir: &Path, case: &Case) -> bool {
    let cp = std::fs::read_to_string(dir.join(CHECKPOINT_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let Some(cp) = cp else { return false };
    cp["version"] == CHECKPOINT_VERSION
        && cp["finished"] != true
        && cp["case"].as_str() == Some(case.to_toml().as_str())
}

/// Runs one job; a panic in it is its failure, not the set's.
fn run_one(job: &Job, interrupt: &Arc<AtomicBool>) -> Status {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_guarded(job, interrupt)))
        .unwrap_or_else(|panic| {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".into());
            Status::Failed(format!("the run panicked: {what}"))
        })
}

fn run_guarded(job: &Job, interrupt: &Arc<AtomicBool>) -> Status {
    if is_complete(&job.dir, &job.case) {
        return Status::Unchanged;
    }
    let opts = Options {
        force: true,
        interrupt: interrupt.clone(),
        ..Options::default()
    };
    let report = if is_resumable(&job.dir, &job.case) {
        driver::resume(&job.dir, Some(job.case.clone()), None, &opts, &mut Quiet)
    } else {
        driver::run(job.case.clone(), &job.dir, &opts, &mut Quiet)
    };
    match report {
        Ok(r) => match r.stopped {
            None => Status::Finished,
            Some(Stop::Interrupted { .. }) => Status::Interrupted,
            Some(Stop::Failed { error, .. }) => Status::Failed(error.to_string()),
        },
        Err(e) => Status::Failed(e.to_string()),
    }
}

/// Runs `jobs` on `threads` workers, the costliest first (by cells ×
/// simulated time, so that a long run does not start last); shows one
/// progress bar for the whole set on a terminal when `progress`. Results
/// are in the jobs' order.
pub fn run_all(
    jobs: &[Job],
    threads: usize,
    interrupt: &Arc<AtomicBool>,
    progress: bool,
) -> Vec<JobResult> {
    let total = jobs.len();
    let bar = (progress && std::io::IsTerminal::is_terminal(&std::io::stderr())).then(|| {
        let bar = ProgressBar::new(total as u64);
        bar.set_style(
            ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} runs {msg} ETA {eta}")
                .expect("static template")
                .progress_chars("=> "),
        );
        bar.set_prefix("runs");
        bar.enable_steady_tick(std::time::Duration::from_secs(1));
        bar
    });
    let cost = |j: &Job| (j.case.mesh.cells_x * j.case.mesh.cells_y) as f64 * j.case.time.end;
    let mut order: Vec<usize> = (0..total).collect();
    order.sort_by(|&a, &b| cost(&jobs[b]).total_cmp(&cost(&jobs[a])));
    let next = AtomicUsize::new(0);
    let running = AtomicUsize::new(0);
    let failed = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<JobResult>>> = Mutex::new(vec![None; total]);
    let start = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads.clamp(1, total.max(1)) {
            s.spawn(|| {
                loop {
                    if interrupt.load(Ordering::Relaxed) {
                        break;
                    }
                    let Some(&k) = order.get(next.fetch_add(1, Ordering::SeqCst)) else {
                        break;
                    };
                    let job = &jobs[k];
                    running.fetch_add(1, Ordering::SeqCst);
                    let status = run_one(job, interrupt);
                    running.fetch_sub(1, Ordering::SeqCst);
                    if matches!(status, Status::Failed(_)) {
                        failed.fetch_add(1, Ordering::SeqCst);
                    }
                    results.lock().expect("no panic while held")[k] = Some(JobResult {
                        name: job.name.clone(),
                        dir: job.dir.clone(),
                        status,
                    });
                    if let Some(bar) = &bar {
                        bar.inc(1);
                        bar.set_message(format!(
                            "({} running, {} failed, {:.0} s)",
                            running.load(Ordering::SeqCst),
                            failed.load(Ordering::SeqCst),
                            start.elapsed().as_secs_f64()
                        ));
                    }
                }
            });
        }
    });
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    results
        .into_inner()
        .expect("no panic while held")
        .into_iter()
        .zip(jobs)
        .map(|(r, job)| {
            r.unwrap_or(JobResult {
                name: job.name.clone(),
                dir: job.dir.clone(),
                status: Status::Interrupted,
            })
        })
        .collect()
}

/// The threads to use by default: the available cores.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
