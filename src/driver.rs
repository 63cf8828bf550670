//! The run driver: one run of a case, or a resumed or extended run, from
//! its directory to its outputs. The command line (`dilatant run`) and any
//! other front end call it; it owns the run directory's lock, the
//! checkpoints, the output files and the exit status, and reports progress
//! and warnings through a [`Monitor`].

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::case::{Case, sanitise_name};
use crate::diagnostics::FieldFrame;
use crate::fmt::number;
use crate::output::{CHECKPOINT_FILE, RunDir, RunDirError, Summary};
use crate::simulation::{Checkpoint, Observer, RunError, Simulation, Stage, Stop};
use crate::solver::stepper::Trace;

/// What a front end shows while a run goes.
pub trait Monitor: Send {
    /// After every accepted step: stage, time in the stage, its end, step.
    fn progress(&mut self, _stage: Stage, _t: f64, _t_end: f64, _dt: f64) {}
    /// A warning (issued once per condition).
    fn warning(&mut self, _message: &str) {}
}

/// A monitor that shows nothing.
pub struct Quiet;
impl Monitor for Quiet {}

/// How a run is carried out (not what it computes).
#[derive(Clone, Debug, Default)]
pub struct Options {
    /// Overwrite a directory that holds another case's results.
    pub force: bool,
    /// Raised (e.g. by a signal handler) to stop at the next step; the run
    /// then writes its outputs and a checkpoint to resume from.
    pub interrupt: Arc<AtomicBool>,
    /// Developer diagnostics of the stepper.
    pub trace: Trace,
}

/// The end of a run that could be carried out.
#[derive(Debug)]
pub struct Report {
    pub dir: PathBuf,
    pub summary: Summary,
    /// `None` when the run reached `time.end`.
    pub stopped: Option<Stop>,
}

/// The default output directory of `case`: `runs/<name>`, and for a
/// variant made with `--set` overrides, `runs/<name>@<key>=<value>...`
/// (the last segment of each key; `name` and `description` overrides add
/// nothing), as one sanitised path component.
pub fn default_dir(case: &Case, overrides: &[String]) -> PathBuf {
    let mut dir = case.name.clone();
    let named = overrides
        .iter()
        .any(|o| o.split('=').next().map(str::trim) == Some("name"));
    if !named {
        for item in overrides {
            let Some((key, value)) = item.split_once('=') else {
                continue;
            };
            let key = key.trim();
            if key == "description" {
                continue;
            }
            let leaf = key.rsplit('.').next().unwrap_or(key);
            dir.push('@');
            dir.push_str(leaf);
            dir.push('=');
            dir.push_str(value.trim().trim_matches('"'));
        }
    }
    Path::new("runs").join(sanitise_name(&dir))
}

/// The description of a variant (`variant of <name>: k=v, ...`, see
/// [`Case::parse`]) with its `time.end` item set to `end`; any other
/// description as it is.
fn extended_description(description: &str, end: f64) -> String {
    let Some((head, items)) = description
        .strip_prefix("variant of ")
        .and_then(|rest| rest.split_once(": "))
    else {
        return description.to_string();
    };
    let items: Vec<String> = items
        .split(", ")
        .map(|item| {
            if item.starts_with("time.end=") {
                format!("time.end={}", number(end))
            } else {
                item.to_string()
            }
        })
        .collect();
    format!("variant of {head}: {}", items.join(", "))
}

fn dir_error(e: RunDirError) -> RunError {
    match e {
        RunDirError::Io(..) => RunError::Io(e.to_string()),
        RunDirError::OtherCase(_) | RunDirError::Locked(_) => RunError::BadInput(e.to_string()),
    }
}

/// Runs `case` from the start into `dir`.
pub fn run(
    case: Case,
    dir: &Path,
    opts: &Options,
    monitor: &mut dyn Monitor,
) -> Result<Report, RunError> {
    let start = Instant::now();
    let sim = simulation(case, opts);
    // An unreachable φ0 is bad input: found before anything is written.
    sim.plastic_fraction().map_err(RunError::BadInput)?;
    let run_dir = RunDir::create(dir, &sim.case, opts.force).map_err(dir_error)?;
    run_dir
        .write_case(&sim.case)
        .map_err(|e| RunError::Io(format!("cannot write to {}: {e}", dir.display())))?;
    // Outputs of an earlier run of the same case in this directory are
    // replaced; its checkpoint must not be resumed into this run.
    let _ = std::fs::remove_file(dir.join(CHECKPOINT_FILE));
    execute(&sim, &run_dir, None, start, monitor)
}

/// Continues the run in `dir` from its checkpoint: an interrupted run, or a
/// finished (or interrupted) one extended to `end` seconds after the tilt.
/// `case` replaces the checkpoint's own case (it must be the same case).
pub fn resume(
    dir: &Path,
    case: Option<Case>,
    end: Option<f64>,
    opts: &Options,
    monitor: &mut dyn Monitor,
) -> Result<Report, RunError> {
    let start = Instant::now();
    let run_dir = RunDir::open(dir).map_err(dir_error)?;
    let checkpoint = run_dir.read_checkpoint().map_err(RunError::BadInput)?;
    let mut case = match case {
        Some(c) => c,
        None => Case::parse(
            &checkpoint.case,
            &dir.join(CHECKPOINT_FILE).display().to_string(),
            "case",
            &[],
        )
        .map_err(|e| RunError::BadInput(format!("the checkpoint's case is not valid: {e}")))?,
    };
    if let Some(t) = end {
        case.time.end = t;
        case.description = extended_description(&case.description, t);
        let problems = case.validate();
        if let Some((key, message)) = problems.into_iter().next() {
            return Err(RunError::BadInput(format!("--set: `{key}`: {message}")));
        }
    }
    let reached = checkpoint.run.as_ref().map_or(0.0, |r| r.t_end);
    if checkpoint.finished && case.time.end <= reached {
        return Err(RunError::BadInput(format!(
            "the run in {} has finished at time.end = {reached} s; extend it with \
             `dilatant run --resume {} --set time.end=T` and T > {reached}",
            dir.display(),
            dir.display()
        )));
    }
    let sim = simulation(case, opts);
    if end.is_some() {
        run_dir
            .write_case(&sim.case)
            .map_err(|e| RunError::Io(format!("cannot write to {}: {e}", dir.display())))?;
    }
    execute(&sim, &run_dir, Some(checkpoint), start, monitor)
}

fn simulation(case: Case, opts: &Options) -> Simulation {
    let mut sim = Simulation::new(case);
    sim.interrupt = opts.interrupt.clone();
    sim.trace = opts.trace.clone();
    sim
}

/// Writes checkpoints (with the wall time so far) and forwards progress.
struct Writer<'a> {
    dir: &'a RunDir,
    monitor: &'a mut dyn Monitor,
    start: Instant,
}

impl Observer for Writer<'_> {
    fn checkpoint(&mut self, c: &Checkpoint) -> Result<(), RunError> {
        let mut c = c.clone();
        if let Some(run) = &mut c.run {
            run.wall_seconds += self.start.elapsed().as_secs_f64();
            run.work_seconds = run.work_seconds.plus(&c.stepper.stats);
        }
        self.dir.write_checkpoint(&c).map_err(|e| {
            RunError::Io(format!(
                "cannot write a checkpoint in {}: {e}",
                self.dir.dir.display()
            ))
        })
    }

    fn progress(&mut self, stage: Stage, t: f64, t_end: f64, dt: f64) {
        self.monitor.progress(stage, t, t_end, dt);
    }

    fn warning(&mut self, message: &str) {
        self.monitor.warning(message);
    }

    fn fields(&mut self, index: usize, frame: &FieldFrame, times: &[f64]) -> Result<(), RunError> {
        self.dir.write_fields(index, frame, times).map_err(|e| {
            RunError::Io(format!(
                "cannot write fields in {}: {e}",
                self.dir.dir.display()
            ))
        })
    }
}

fn execute(
    sim: &Simulation,
    run_dir: &RunDir,
    resume: Option<Checkpoint>,
    start: Instant,
    monitor: &mut dyn Monitor,
) -> Result<Report, RunError> {
    let mut writer = Writer {
        dir: run_dir,
        monitor,
        start,
    };
    let outcome = sim.run_from(&mut writer, resume)?;
    let wall = outcome.wall_seconds_before + start.elapsed().as_secs_f64();
    let summary = run_dir.write_outcome(sim, &outcome, wall).map_err(|e| {
        RunError::Io(format!(
            "cannot write outputs to {}: {e}",
            run_dir.dir.display()
        ))
    })?;
    Ok(Report {
        dir: run_dir.dir.clone(),
        summary,
        stopped: outcome.stopped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_get_their_own_directories() {
        let case = Case::parse("name = \"fig2\"", "t", "t", &[]).unwrap();
        assert_eq!(default_dir(&case, &[]), Path::new("runs/fig2"));
        let sets = [
            "physics.slope_deg=28".to_string(),
            "closures = \"paper\"".into(),
        ];
        assert_eq!(
            default_dir(&case, &sets),
            Path::new("runs/fig2@slope_deg=28@closures=paper")
        );
        let odd = ["time.profiles=[1, 2]".to_string()];
        assert_eq!(
            default_dir(&case, &odd),
            Path::new("runs/fig2@profiles=_1,_2_")
        );
        let named = ["name=mine".to_string(), "physics.slope_deg=28".into()];
        let case = Case::parse("", "t", "t", &named).unwrap();
        assert_eq!(default_dir(&case, &named), Path::new("runs/mine"));
    }
}
