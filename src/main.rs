//! `dilatant`: command line.
//!
//! Exit codes: 0 success, 1 the run failed (diverged; the message names
//! field, cell and time), 2 bad input (a case, a checkpoint or a run
//! directory that cannot be used; nothing is written), 3 an I/O failure
//! (a file could not be written: outputs written before are intact),
//! 130 interrupted (outputs up to the interrupt are written).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use dilatant::case::Case;
use dilatant::driver::{self, Monitor, Options};
use dilatant::fmt::number;
use dilatant::runner::{self, JobResult, Status};
use dilatant::simulation::{RunError, Silent, Simulation, Stage, Stop};
use dilatant::solver::stepper::Trace;

#[derive(Parser)]
#[command(
    version,
    about = "Immersed granular avalanches with dilatancy (Montellà et al. 2021)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a case and write its outputs.
    Run {
        /// Case file (TOML); optional with --resume (the checkpoint holds it).
        #[arg(required_unless_present = "resume")]
        case: Option<PathBuf>,
        /// Continue the run in DIR from its checkpoint (bit-identical to an
        /// uninterrupted run); with `--set time.end=T`, extend a finished run.
        #[arg(long, value_name = "DIR", conflicts_with = "out")]
        resume: Option<PathBuf>,
        /// Overwrite an output directory that holds another case's results.
        #[arg(long)]
        force: bool,
        /// Output directory [default: runs/<name>, or runs/<name>@<key>=<value>...
        /// for a variant made with --set].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a case key by dotted path, e.g. physics.slope_deg=28.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// No progress bar or report.
        #[arg(long)]
        quiet: bool,
        /// Developer diagnostics on stderr: a comma-separated list of
        /// newton[=T] (Newton iterations from t = T), cells (with newton: the
        /// cells around the largest update), error (the local error of every
        /// attempt), fail (every failed Newton attempt), linear (the Newton
        /// and GMRES iterations of every step).
        #[arg(long, value_name = "ITEMS")]
        trace: Option<String>,
    },
    /// Validate a case without running it.
    Check {
        case: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Run every point of a sweep, in parallel, into DIR/<point>, and write
    /// DIR/sweep.csv (a row per point: its values and its summary's scalars).
    /// Points already finished by this build are not run again; an
    /// interrupted sweep continues where it stopped when rerun.
    Sweep {
        /// Case file: the base case, with a `[sweep]` table unless --vary is given.
        case: PathBuf,
        /// A key and its values, e.g. physics.slope_deg=25,28,30 (repeatable;
        /// replaces the file's [sweep]).
        #[arg(long, value_name = "KEY=V1,V2,...")]
        vary: Vec<String>,
        /// Combine the --vary lists side by side instead of every combination.
        #[arg(long)]
        zip: bool,
        /// Runs at once [default: the available cores].
        #[arg(long, value_name = "N")]
        jobs: Option<usize>,
        /// Output directory [default: runs/<case name>.sweep].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a key of every point, as for `run`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// No progress bar or report.
        #[arg(long)]
        quiet: bool,
    },
    /// Reproduce a paper's results: every run, the figures (PNG and SVG) and
    /// REPORT.md, with the experiments overlaid.
    Reproduce {
        /// The paper.
        #[arg(value_enum)]
        paper: Paper,
        /// Output directory (figures, REPORT.md, runs/).
        #[arg(long, default_value = "reproduction")]
        out: PathBuf,
        /// Runs at once [default: the available cores].
        #[arg(long, value_name = "N")]
        jobs: Option<usize>,
        /// Coarser mesh, shorter runs: the same figures and report in under
        /// a minute, for a smoke test (the numbers are not for comparison).
        #[arg(long)]
        quick: bool,
        /// Also the 2-D box of §3.5 at φ0 = 0.566, 0.580, 0.592, each with
        /// its column at the box's K2 and at K2 = 1: figure 15 and the
        /// box's fields (tens of minutes; with --quick, the quick box: minutes).
        #[arg(long = "box")]
        boxes: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Plot a run directory (time series and profiles, with the experiment
    /// of its φ0 if there is one), or a sweep directory (the varied
    /// parameter against the key scalars, and every point).
    Plot {
        /// A run's output directory, or a sweep's (holding sweep.csv).
        dir: PathBuf,
        /// Where the figures go [default: DIR/plots].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Other runs whose probe curves (`u_probe`, `p_probe`) a box's
        /// `box_slope` figure overlays, e.g. the 1-D column of the same bed
        /// (paper figure 15)
        #[arg(long = "with", value_name = "RUN_DIR")]
        with: Vec<PathBuf>,
    },
    /// Compare two runs' time series: for each column, the largest
    /// difference over the samples both hold, relative to the first run's
    /// largest magnitude (a resolution study's measure, docs/CONVERGENCE.md)
    Compare {
        /// The reference run's directory (e.g. the finer mesh).
        reference: PathBuf,
        /// The other run's directory.
        other: PathBuf,
        /// Columns of timeseries.csv to compare.
        #[arg(long, value_delimiter = ',', default_value = "u_probe,p_probe")]
        columns: Vec<String>,
        /// Exit with status 1 unless every column is within this many per
        /// cent.
        #[arg(long, value_name = "PERCENT")]
        within: Option<f64>,
        /// Take the differences up to this time only (relative to the
        /// reference's largest magnitude over all the common samples) [s]
        #[arg(long, value_name = "T")]
        until: Option<f64>,
    },
    /// Benchmark: the φ0 = 0.592 figure-2 case, settling included, 250
    /// cells; or, with --case, any case as it stands (e.g. a Hele-Shaw box)
    Bench {
        /// Simulated time after the tilt [s]; with --case, the case's own
        /// time.end unless given
        #[arg(long)]
        end: Option<f64>,
        /// Benchmark this case file instead (no output is written)
        #[arg(long, value_name = "FILE")]
        case: Option<PathBuf>,
        /// Override a case key, as for `run` (e.g. `--set mesh.cells_y=125`).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

/// The papers `reproduce` knows.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Paper {
    /// Montellà, Chauchat, Chareyre, Bonamy & Hsu, J. Fluid Mech. 925 A13
    /// (2021): the 1-D runs of §3.1–3.4, figures 2–12 and table 4.
    Montella2021,
}

/// The benchmark case (also `cases/fig2_phi0_0.592.toml`).
const BENCH_CASE: &str = include_str!("../cases/fig2_phi0_0.592.toml");

/// Exit code of an I/O failure.
const EXIT_IO: u8 = 3;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Run {
            case,
            resume,
            force,
            out,
            set,
            quiet,
            trace,
        } => {
            let trace = match trace.as_deref().map(Trace::parse).transpose() {
                Ok(t) => t.unwrap_or_default(),
                Err(e) => return bad_input(&e),
            };
            let opts = Options {
                force,
                trace,
                ..Options::default()
            };
            on_interrupt(&opts.interrupt);
            match resume {
                Some(dir) => resume_run(case.as_deref(), &dir, &set, quiet, &opts),
                None => run(
                    case.as_deref().expect("clap: case or --resume"),
                    out,
                    &set,
                    quiet,
                    &opts,
                ),
            }
        }
        Command::Check { case, set } => check(&case, &set),
        Command::Sweep {
            case,
            vary,
            zip,
            jobs,
            out,
            set,
            quiet,
        } => sweep(&case, &vary, zip, jobs, out, &set, quiet),
        Command::Reproduce {
            paper: Paper::Montella2021,
            out,
            jobs,
            quick,
            boxes,
            quiet,
        } => reproduce(out, jobs, quick, boxes, quiet),
        Command::Plot { dir, out, with } => plot(&dir, out, &with),
        Command::Bench { end, case, set } => bench(end, case.as_deref(), &set),
        Command::Compare {
            reference,
            other,
            columns,
            within,
            until,
        } => compare(&reference, &other, &columns, within, until),
    }
}

/// Sets `flag` on Ctrl-C (or SIGTERM): runs stop at their next step with
/// their outputs and checkpoint written.
fn on_interrupt(flag: &Arc<AtomicBool>) {
    let flag = flag.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("warning: no signal handler ({e}); Ctrl-C will not save outputs");
    }
}

fn bad_input(message: &str) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::from(2)
}

fn run_error(e: &RunError) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::from(match e {
        RunError::BadInput(_) => 2,
        RunError::Io(_) => EXIT_IO,
    })
}

fn check(path: &Path, set: &[String]) -> ExitCode {
    let case = match Case::load(path, set) {
        Ok(c) => c,
        Err(e) => return bad_input(&e.to_string()),
    };
    for w in case.warnings() {
        eprintln!("warning: {w}");
    }
    let sim = Simulation::new(case);
    match sim.plastic_fraction() {
        Ok(phi_pl) => {
            println!(
                "{}: ok ({}; φ_pl,0 = {phi_pl:.5}, {} cells, {} s after the tilt)",
                path.display(),
                sim.case.name,
                sim.case.mesh.cells_y,
                sim.case.time.end
            );
            ExitCode::SUCCESS
        }
        Err(e) => bad_input(&format!("{}: {e}", path.display())),
    }
}

/// Progress bar on a terminal; warnings on stderr.
struct Progress {
    bar: Option<ProgressBar>,
    stage: Option<Stage>,
    quiet: bool,
}

impl Progress {
    fn new(quiet: bool) -> Progress {
        let bar = (!quiet && std::io::IsTerminal::is_terminal(&std::io::stderr())).then(|| {
            let bar = ProgressBar::new(1000);
            bar.set_style(
                ProgressStyle::with_template("{prefix:>10} [{bar:40}] {msg} ETA {eta}")
                    .expect("static template")
                    .progress_chars("=> "),
            );
            bar
        });
        Progress {
            bar,
            stage: None,
            quiet,
        }
    }
}

impl Monitor for Progress {
    fn progress(&mut self, stage: Stage, t: f64, t_end: f64, dt: f64) {
        let Some(bar) = &self.bar else { return };
        if self.stage != Some(stage) {
            self.stage = Some(stage);
            bar.reset();
            bar.set_prefix(match stage {
                Stage::Settling => "settling",
                Stage::Avalanche => "avalanche",
            });
        }
        bar.set_position((1000.0 * t / t_end).min(1000.0) as u64);
        bar.set_message(format!("t = {t:.2} / {t_end} s, Δt = {dt:.2e} s"));
    }

    fn warning(&mut self, message: &str) {
        if self.quiet {
            return;
        }
        match &self.bar {
            Some(bar) => bar.suspend(|| eprintln!("warning: {message}")),
            None => eprintln!("warning: {message}"),
        }
    }
}

fn run(path: &Path, out: Option<PathBuf>, set: &[String], quiet: bool, opts: &Options) -> ExitCode {
    let case = match Case::load(path, set) {
        Ok(c) => c,
        Err(e) => return bad_input(&e.to_string()),
    };
    let dir = out.unwrap_or_else(|| driver::default_dir(&case, set));
    let mut progress = Progress::new(quiet);
    let report = driver::run(case, &dir, opts, &mut progress);
    finish(report, progress, quiet)
}

fn resume_run(
    case: Option<&Path>,
    dir: &Path,
    set: &[String],
    quiet: bool,
    opts: &Options,
) -> ExitCode {
    // A resume may change time.end only (to extend the run).
    let mut end = None;
    for item in set {
        let parsed = item
            .split_once('=')
            .filter(|(k, _)| k.trim() == "time.end")
            .map(|(_, v)| v.trim().parse::<f64>());
        match parsed {
            Some(Ok(t)) => end = Some(t),
            Some(Err(_)) => {
                return bad_input(&format!("--set: `time.end`: `{item}`: expected a number"));
            }
            None => {
                return bad_input(&format!(
                    "--set {item}: a resumed run keeps its case; only time.end may change \
                     (to extend it)"
                ));
            }
        }
    }
    let case = match case {
        Some(path) => match Case::load(path, &[]) {
            Ok(c) => Some(c),
            Err(e) => return bad_input(&e.to_string()),
        },
        None => None,
    };
    if !quiet {
        println!("resuming the run in {}", dir.display());
    }
    let mut progress = Progress::new(quiet);
    let report = driver::resume(dir, case, end, opts, &mut progress);
    finish(report, progress, quiet)
}

fn finish(report: Result<driver::Report, RunError>, progress: Progress, quiet: bool) -> ExitCode {
    if let Some(bar) = &progress.bar {
        bar.finish_and_clear();
    }
    let report = match report {
        Ok(r) => r,
        Err(e) => return run_error(&e),
    };
    let s = &report.summary;
    let dir = report.dir.display();
    let num =
        |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    if !quiet {
        println!(
            "{}: φ_pl,0 = {:.5}, φ0 = {}, h0 = {} mm; t = {} s after the tilt in {} steps \
             ({} settling), {:.2} s wall",
            s.name,
            s.phi_pl0,
            num(s.phi0, 5),
            num(s.h0.map(|h| h * 1e3), 3),
            s.t_final,
            s.steps,
            s.settle_steps,
            s.wall_seconds
        );
        println!(
            "  v*_surf final {} (max {} at t = {} s), p_bottom in [{}, {}] Pa; \
             steady v* {} (closed form), {} (in this column)",
            num(s.u_surf_star_final, 5),
            num(s.u_surf_star_max, 5),
            num(s.t_u_surf_max, 1),
            num(s.p_bottom_min, 3),
            num(s.p_bottom_max, 3),
            s.steady_u_surf_star
                .map_or("none (below yield)".into(), |v| format!("{v:.5}")),
            num(s.steady_u_surf_star_column, 5),
        );
        println!("  outputs in {dir}");
    }
    match report.stopped {
        None => ExitCode::SUCCESS,
        Some(Stop::Interrupted { t }) => {
            let when = if s.steps == 0 && s.t_final == 0.0 {
                "during the settling stage".to_string()
            } else {
                format!("at t = {} s after the tilt", number(t))
            };
            eprintln!(
                "interrupted {when}; outputs so far are in {dir}\n  \
                 continue with: dilatant run --resume {dir}"
            );
            ExitCode::from(130)
        }
        Some(Stop::Failed { error, stage }) => {
            eprintln!(
                "error: the run failed in the {stage:?} stage: {error}\n  \
                 state at failure: {dir}/failure_state.csv (a box: also failure_state.vtr; \
                 last good state: {dir}/checkpoint.json)"
            );
            ExitCode::from(1)
        }
    }
}

fn bench(end: Option<f64>, file: Option<&Path>, set: &[String]) -> ExitCode {
    let mut overrides = vec!["time.profiles=[]".to_string()];
    let (text, origin) = match file {
        None => {
            overrides.push("bed.init=settle".into());
            overrides.push(format!("time.end={}", end.unwrap_or(600.0)));
            (
                BENCH_CASE.to_string(),
                "cases/fig2_phi0_0.592.toml".to_string(),
            )
        }
        Some(path) => match std::fs::read_to_string(path) {
            Ok(t) => {
                overrides.extend(end.map(|e| format!("time.end={e}")));
                (t, path.display().to_string())
            }
            Err(e) => return bad_input(&format!("{}: {e}", path.display())),
        },
    };
    overrides.extend(set.iter().cloned());
    let case = match Case::parse(&text, &origin, "bench", &overrides) {
        Ok(c) => c,
        Err(e) => return bad_input(&e.to_string()),
    };
    let end = case.time.end;
    let cells = case.mesh.cells_y * case.mesh.cells_x;
    let sim = Simulation::new(case);
    let start = Instant::now();
    let outcome = match sim.run(&mut Silent) {
        Ok(o) => o,
        Err(e) => return run_error(&e),
    };
    let wall = start.elapsed().as_secs_f64();
    let total = outcome.stats.plus(&outcome.initial.settle_stats);
    let steps = total.steps;
    let rejected = total.rejected_error + total.rejected_newton;
    let settling = match sim.case.bed.init {
        dilatant::case::BedInit::Settle => format!("settling {} s + ", sim.case.bed.settle_time),
        _ => "static bed + ".into(),
    };
    println!(
        "bench {origin}, {} × {} = {cells} cells, {settling}{end} s avalanche",
        sim.case.mesh.cells_x, sim.case.mesh.cells_y
    );
    println!(
        "wall {wall:.3} s; steps {steps} ({} settling), {rejected} rejected; \
         Newton iterations {}; Jacobians {} ({} partial), residuals {} (+{} windowed); \
         {:.0} ns per cell-step; {:.0} ns per cell-Newton-iteration",
        outcome.initial.settle_steps,
        total.newton_iterations,
        total.jacobians,
        total.partial_jacobians,
        total.residuals,
        total.window_residuals,
        wall * 1e9 / (steps as f64 * cells as f64),
        wall * 1e9 / (total.newton_iterations as f64 * cells as f64)
    );
    println!(
        "time: assembly {:.3} s, linear solves {:.3} s (factorisations {:.3} s, {} of them; \
         {} Krylov iterations, {} fallbacks), other {:.3} s; cells refilled: {}",
        total.assembly_ns as f64 * 1e-9,
        total.linear_ns as f64 * 1e-9,
        total.factorisation_ns as f64 * 1e-9,
        total.factorisations,
        total.krylov_iterations,
        total.krylov_fallbacks,
        wall - (total.assembly_ns + total.linear_ns) as f64 * 1e-9,
        total.refilled_cells
    );
    let p_min = outcome
        .samples
        .iter()
        .map(|s| s.p_bottom)
        .fold(f64::INFINITY, f64::min);
    if let Some(last) = outcome.samples.last() {
        println!(
            "phi0 {:.5}, h0 {:.4e} m; p_bottom min {p_min:.4} Pa; u_surf* at {} s {:.6}",
            outcome.initial.phi0.unwrap_or(f64::NAN),
            outcome.initial.h0.unwrap_or(f64::NAN),
            last.t,
            last.u_surf_star.unwrap_or(f64::NAN)
        );
    }
    match outcome.stopped {
        None => ExitCode::SUCCESS,
        Some(s) => {
            eprintln!("bench run did not finish: {s:?}");
            ExitCode::from(1)
        }
    }
}

/// Prints what became of a set of runs; the exit code: 130 if interrupted,
/// 1 if any failed (each listed with its message), else 0.
fn report_set(results: &[JobResult], quiet: bool, rerun: &str) -> ExitCode {
    let count = |f: &dyn Fn(&Status) -> bool| results.iter().filter(|r| f(&r.status)).count();
    let finished = count(&|s| *s == Status::Finished);
    let unchanged = count(&|s| *s == Status::Unchanged);
    let interrupted = count(&|s| *s == Status::Interrupted);
    let failed: Vec<&JobResult> = results
        .iter()
        .filter(|r| matches!(r.status, Status::Failed(_)))
        .collect();
    if !quiet {
        println!(
            "{} runs: {finished} finished, {unchanged} unchanged (already finished by this \
             build), {} failed, {interrupted} interrupted or not started",
            results.len(),
            failed.len()
        );
    }
    for r in &failed {
        if let Status::Failed(m) = &r.status {
            eprintln!("error: run {} failed ({}): {m}", r.name, r.dir.display());
        }
    }
    if interrupted > 0 {
        eprintln!("interrupted; continue with: {rerun}");
        ExitCode::from(130)
    } else if failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

/// Quotes a path for a shell command line if it needs it.
fn shell_path(p: &Path) -> String {
    let s = p.display().to_string();
    if s.chars()
        .all(|c| c.is_ascii_alphanumeric() || "/._-=@+,".contains(c))
    {
        s
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

fn sweep(
    path: &Path,
    vary: &[String],
    zip: bool,
    jobs: Option<usize>,
    out: Option<PathBuf>,
    set: &[String],
    quiet: bool,
) -> ExitCode {
    let origin = path.display().to_string();
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) => return bad_input(&format!("{origin}: cannot read the case file: {e}")),
    };
    let (base, from_file) = match dilatant::sweep::split_case(&text) {
        Ok(x) => x,
        Err(e) => return bad_input(&format!("{origin}: {e}")),
    };
    let plan = if vary.is_empty() {
        match from_file {
            Some(mut s) => {
                if zip {
                    s.mode = dilatant::sweep::Mode::Zip;
                }
                s.check().map(|()| s)
            }
            None => Err(format!(
                "{origin} has no [sweep] table: give the values with --vary KEY=V1,V2,..."
            )),
        }
    } else {
        dilatant::sweep::Sweep::from_args(vary, zip)
    };
    let plan = match plan {
        Ok(p) => p,
        Err(e) => return bad_input(&e),
    };
    let stem = path
        .file_stem()
        .map_or("case".into(), |s| s.to_string_lossy().into_owned());
    let dir = match out {
        Some(d) => d,
        None => match Case::parse(&base, &origin, &stem, set) {
            Ok(c) => PathBuf::from("runs").join(format!("{}.sweep", c.name)),
            Err(e) => return bad_input(&e.to_string()),
        },
    };
    let jobs_list = match dilatant::sweep::jobs(&base, &origin, &stem, &plan, set, &dir) {
        Ok(j) => j,
        Err(e) => return bad_input(&e),
    };
    let threads = jobs.unwrap_or_else(runner::default_threads);
    if !quiet {
        println!(
            "sweep of {} points into {} on {threads} threads",
            jobs_list.len(),
            dir.display()
        );
    }
    let interrupt = Arc::new(AtomicBool::new(false));
    on_interrupt(&interrupt);
    let plain: Vec<runner::Job> = jobs_list.iter().map(|(_, j)| j.clone()).collect();
    let results = runner::run_all(&plain, threads, &interrupt, !quiet);
    let table = dir.join("sweep.csv");
    if let Err(e) = dilatant::output::write_atomic(
        &table,
        &dilatant::sweep::table_csv(&plan, &jobs_list, &results),
    ) {
        eprintln!("error: {}: {e}", table.display());
        return ExitCode::from(EXIT_IO);
    }
    if !quiet {
        println!("  table of the points: {}", table.display());
    }
    let rerun = std::env::args()
        .map(|a| shell_path(Path::new(&a)))
        .collect::<Vec<_>>()
        .join(" ");
    report_set(&results, quiet, &rerun)
}

fn reproduce(out: PathBuf, jobs: Option<usize>, quick: bool, boxes: bool, quiet: bool) -> ExitCode {
    let threads = jobs.unwrap_or_else(runner::default_threads);
    let interrupt = Arc::new(AtomicBool::new(false));
    on_interrupt(&interrupt);
    if !quiet {
        println!(
            "reproducing Montellà et al. (2021){} into {} on {threads} threads",
            if quick { ", quick mode" } else { "" },
            out.display()
        );
    }
    let start = Instant::now();
    let opts = dilatant::reproduce::Options {
        out: out.clone(),
        threads,
        quick,
        progress: !quiet,
        interrupt,
        boxes,
    };
    let done = match dilatant::reproduce::reproduce(&opts) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_IO);
        }
    };
    let rerun = std::env::args()
        .map(|a| shell_path(Path::new(&a)))
        .collect::<Vec<_>>()
        .join(" ");
    let code = report_set(&done.results, quiet, &rerun);
    if !quiet && !done.figures.is_empty() {
        println!(
            "  {} figure files and {} in {}; {:.1} s wall",
            done.figures.len(),
            done.report.display(),
            out.display(),
            start.elapsed().as_secs_f64()
        );
    }
    code
}

fn plot(dir: &Path, out: Option<PathBuf>, with: &[PathBuf]) -> ExitCode {
    let out = out.unwrap_or_else(|| dir.join("plots"));
    match dilatant::plot_run::plot_dir(dir, &out, with) {
        Ok(files) => {
            for f in &files {
                println!("{}", f.display());
            }
            ExitCode::SUCCESS
        }
        Err(dilatant::plot_run::PlotError::Input(e)) => bad_input(&e),
        Err(dilatant::plot_run::PlotError::Io(e)) => {
            eprintln!("error: {e}");
            ExitCode::from(EXIT_IO)
        }
    }
}

fn compare(
    reference: &Path,
    other: &Path,
    columns: &[String],
    within: Option<f64>,
    until: Option<f64>,
) -> ExitCode {
    let read = |dir: &Path| {
        let path = dir.join("timeseries.csv");
        std::fs::read_to_string(&path)
            .map(|text| dilatant::results::Table::parse(&text))
            .map_err(|e| format!("{}: {e}", path.display()))
    };
    let (a, b) = match (read(reference), read(other)) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => return bad_input(&e),
    };
    println!(
        "{:<16} {:>8} {:>13} {:>13} {:>9} {:>10}",
        "column", "samples", "largest |a|", "max |a - b|", "relative", "at t [s]"
    );
    if let Some(end) = until {
        println!("(differences up to t = {end} s)");
    }
    let mut ok = true;
    for c in columns {
        match dilatant::results::compare(&a, &b, c, until) {
            Ok(d) => {
                let pct = 100.0 * d.relative();
                ok &= within.is_none_or(|w| pct <= w);
                println!(
                    "{:<16} {:>8} {:>13.4e} {:>13.4e} {:>8.3}% {:>10}",
                    d.column, d.samples, d.largest, d.difference, pct, d.at
                );
            }
            Err(e) => return bad_input(&format!("{c}: {e}")),
        }
    }
    if let Some(w) = within {
        println!("{} within {w} %", if ok { "all" } else { "not all" });
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
