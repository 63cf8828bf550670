//! `dilatant`: command line.
//!
//! Exit codes: 0 success, 1 the run failed (diverged), 2 bad input,
//! 130 interrupted (outputs up to the interrupt are written).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use dilatant::case::Case;
use dilatant::output::{CHECKPOINT_FILE, RunDir, RunDirError};
use dilatant::simulation::{Checkpoint, Observer, Simulation, Stage, Stop};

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
        /// Continue the run whose checkpoint is in DIR (bit-identical to an
        /// uninterrupted run).
        #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "set"])]
        resume: Option<PathBuf>,
        /// Overwrite an output directory that holds another case's results.
        #[arg(long)]
        force: bool,
        /// Output directory [default: runs/<case name>/].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a case key by dotted path, e.g. physics.slope_deg=28.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// No progress bar or report.
        #[arg(long)]
        quiet: bool,
    },
    /// Validate a case without running it.
    Check {
        case: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Benchmark: the φ0 = 0.592 figure-2 case, settling included, 250 cells.
    Bench {
        /// Simulated time after the tilt [s].
        #[arg(long, default_value_t = 600.0)]
        end: f64,
        /// Override a case key, as for `run` (e.g. `--set mesh.cells_y=125`).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

/// The benchmark case (also `cases/fig2_phi0_0.592.toml`).
const BENCH_CASE: &str = include_str!("../cases/fig2_phi0_0.592.toml");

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
        } => match resume {
            Some(dir) => resume_run(case.as_deref(), &dir, quiet),
            None => run(
                case.as_deref().expect("clap: case or --resume"),
                out,
                &set,
                quiet,
                force,
            ),
        },
        Command::Check { case, set } => match Case::load(&case, &set) {
            Ok(c) => {
                let sim = Simulation::new(c);
                match sim.plastic_fraction() {
                    Ok(phi_pl) => {
                        println!(
                            "{}: ok ({}; φ_pl,0 = {phi_pl:.5}, {} cells, {} s after the tilt)",
                            case.display(),
                            sim.case.name,
                            sim.case.mesh.cells_y,
                            sim.case.time.end
                        );
                        ExitCode::SUCCESS
                    }
                    Err(e) => bad_input(&format!("{}: {e}", case.display())),
                }
            }
            Err(e) => bad_input(&e.to_string()),
        },
        Command::Bench { end, set } => bench(end, &set),
    }
}

fn bad_input(message: &str) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::from(2)
}

/// Progress bar on a terminal; nothing otherwise. Writes checkpoints when
/// it has a run directory.
struct Progress {
    bar: Option<ProgressBar>,
    stage: Option<Stage>,
    dir: Option<RunDir>,
}

impl Progress {
    fn new(show: bool) -> Progress {
        let bar = (show && std::io::IsTerminal::is_terminal(&std::io::stderr())).then(|| {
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
            dir: None,
        }
    }
}

impl Observer for Progress {
    fn checkpoint(&mut self, c: &Checkpoint) -> Result<(), String> {
        match &self.dir {
            Some(d) => d
                .write_checkpoint(c)
                .map_err(|e| format!("cannot write a checkpoint in {}: {e}", d.dir.display())),
            None => Ok(()),
        }
    }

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
        bar.set_position((1000.0 * t / t_end) as u64);
        bar.set_message(format!("t = {t:.2} / {t_end} s, Δt = {dt:.2e} s"));
    }
}

fn run(path: &Path, out: Option<PathBuf>, set: &[String], quiet: bool, force: bool) -> ExitCode {
    let case = match Case::load(path, set) {
        Ok(c) => c,
        Err(e) => return bad_input(&e.to_string()),
    };
    let dir = out.unwrap_or_else(|| Path::new("runs").join(&case.name));
    let sim = Simulation::new(case);
    if let Err(e) = sim.plastic_fraction() {
        return bad_input(&format!("{}: {e}", path.display()));
    }
    let run_dir = match RunDir::create(&dir, &sim, force) {
        Ok(d) => d,
        Err(e @ RunDirError::OtherCase(_)) => return bad_input(&e.to_string()),
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    if let Err(e) = run_dir.write_case(&sim) {
        eprintln!("error: cannot write to {}: {e}", dir.display());
        return ExitCode::from(1);
    }
    execute(&sim, run_dir, None, quiet)
}

fn resume_run(case: Option<&Path>, dir: &Path, quiet: bool) -> ExitCode {
    let run_dir = RunDir::open(dir);
    let checkpoint = match run_dir.read_checkpoint() {
        Ok(c) => c,
        Err(e) => return bad_input(&e),
    };
    let case = match case {
        Some(path) => match Case::load(path, &[]) {
            Ok(c) => c,
            Err(e) => return bad_input(&e.to_string()),
        },
        None => match Case::parse(
            &checkpoint.case,
            &dir.join(CHECKPOINT_FILE).display().to_string(),
            "case",
            &[],
        ) {
            Ok(c) => c,
            Err(e) => return bad_input(&format!("the checkpoint's case is not valid: {e}")),
        },
    };
    let sim = Simulation::new(case);
    if !quiet {
        println!(
            "resuming {} at t = {} s after the tilt",
            sim.case.name, checkpoint.stepper.t
        );
    }
    execute(&sim, run_dir, Some(checkpoint), quiet)
}

fn execute(sim: &Simulation, run_dir: RunDir, resume: Option<Checkpoint>, quiet: bool) -> ExitCode {
    let dir = run_dir.dir.clone();
    let flag = sim.interrupt.clone();
    if let Err(e) =
        ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed))
    {
        eprintln!("warning: no signal handler ({e}); Ctrl-C will not save outputs");
    }
    let start = Instant::now();
    let mut progress = Progress::new(!quiet);
    progress.dir = Some(RunDir::open(&dir));
    let outcome = match sim.run_from(&mut progress, resume) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(if e.contains("checkpoint") { 2 } else { 1 });
        }
    };
    if let Some(bar) = &progress.bar {
        bar.finish_and_clear();
    }
    let wall = start.elapsed().as_secs_f64();
    let summary = match run_dir.write_outcome(sim, &outcome, wall) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: cannot write outputs to {}: {e}", dir.display());
            return ExitCode::from(1);
        }
    };
    if !quiet {
        println!(
            "{}: φ_pl,0 = {:.5}, φ0 = {:.5}, h0 = {:.3} mm; t = {} s after the tilt in {} steps \
             ({} settling), {:.2} s wall",
            summary.name,
            summary.phi_pl0,
            summary.phi0,
            summary.h0 * 1e3,
            summary.t_final,
            summary.steps,
            summary.settle_steps,
            wall
        );
        println!(
            "  v*_surf final {:.5} (max {:.5} at t = {:.1} s), p_bottom in [{:.3}, {:.3}] Pa; \
             steady v* {} (closed form), {} (in this column)",
            summary.u_surf_star_final,
            summary.u_surf_star_max,
            summary.t_u_surf_max,
            summary.p_bottom_min,
            summary.p_bottom_max,
            summary
                .steady_u_surf_star
                .map_or("none (below yield)".into(), |v| format!("{v:.5}")),
            summary
                .steady_u_surf_star_column
                .map_or("none".into(), |v| format!("{v:.5}"))
        );
        println!("  outputs in {}", dir.display());
    }
    match outcome.stopped {
        None => {
            // A finished run needs no checkpoint.
            let _ = std::fs::remove_file(dir.join(CHECKPOINT_FILE));
            ExitCode::SUCCESS
        }
        Some(Stop::Interrupted { t }) => {
            let when = if outcome.samples.is_empty() {
                "during the settling stage".to_string()
            } else {
                format!("at t = {t} s after the tilt")
            };
            eprintln!(
                "interrupted {when}; outputs so far are in {d}\n  \
                 continue with: dilatant run --resume {d}",
                d = dir.display()
            );
            ExitCode::from(130)
        }
        Some(Stop::Failed { error, stage }) => {
            eprintln!(
                "error: the run failed in the {stage:?} stage: {error}\n  \
                 state at failure: {} (last good state: {})",
                dir.join("failure_state.csv").display(),
                dir.join(CHECKPOINT_FILE).display()
            );
            ExitCode::from(1)
        }
    }
}

fn bench(end: f64, set: &[String]) -> ExitCode {
    let mut overrides = vec![
        format!("time.end={end}"),
        "time.profiles=[]".into(),
        "bed.init=settle".into(),
    ];
    overrides.extend(set.iter().cloned());
    let case = match Case::parse(
        BENCH_CASE,
        "cases/fig2_phi0_0.592.toml",
        "bench",
        &overrides,
    ) {
        Ok(c) => c,
        Err(e) => return bad_input(&e.to_string()),
    };
    let cells = case.mesh.cells_y;
    let sim = Simulation::new(case);
    let start = Instant::now();
    let outcome = match sim.run(&mut Progress::new(false)) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    let wall = start.elapsed().as_secs_f64();
    let total = outcome.stats.plus(&outcome.initial.settle_stats);
    let steps = total.steps;
    let (newton, jacobians, partial, residuals, windows) = (
        total.newton_iterations,
        total.jacobians,
        total.partial_jacobians,
        total.residuals,
        total.window_residuals,
    );
    let rejected = total.rejected_error + total.rejected_newton;
    println!(
        "bench fig2 φ0=0.592, {cells} cells, settling {} s + {end} s avalanche",
        sim.case.bed.settle_time
    );
    println!(
        "wall {wall:.3} s; steps {steps} ({} settling), {rejected} rejected; \
         Newton iterations {newton}; Jacobians {jacobians} ({partial} partial), residuals {residuals} \
         (+{windows} windowed); \
         {:.0} ns per cell-step; {:.0} ns per cell-Newton-iteration",
        outcome.initial.settle_steps,
        wall * 1e9 / (steps as f64 * cells as f64),
        wall * 1e9 / (newton as f64 * cells as f64)
    );
    let p_min = outcome
        .samples
        .iter()
        .map(|s| s.p_bottom)
        .fold(f64::INFINITY, f64::min);
    if let Some(last) = outcome.samples.last() {
        println!(
            "phi0 {:.5}, h0 {:.4e} m; p_bottom min {p_min:.4} Pa; u_surf* at {} s {:.6}",
            outcome.initial.phi0, outcome.initial.h0, last.t, last.u_surf_star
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
