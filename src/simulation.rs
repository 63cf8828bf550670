//! One run of a case: initial bed, settling or static start, tilt,
//! avalanche, diagnostics. No file I/O here ([`crate::output`] and
//! [`crate::driver`] write the files); the caller sees progress and stores
//! checkpoints through an [`Observer`].
//!
//! Every output time (time-series rows at multiples of
//! `time.sample_interval`, profile times, the end) is reached by evaluating
//! the integrator's interpolant between accepted steps
//! ([`Stepper::interpolate`]), never by shortening a step: where a run
//! writes or stops does not change its trajectory, so a run extended from
//! 100 s to 200 s writes the same rows as a run straight to 200 s.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::case::{BedInit, Case};
use crate::closures::Closures;
use crate::diagnostics::{
    Diagnostics, FieldFrame, Profile, Sample, Scales, SlopeRow, State, column_phi, paper_bed,
    surface,
};
use crate::mesh::Grid;
use crate::numerics::Numerics;
use crate::solver::discretisation::{CellFields, Discretisation, Workspace};
use crate::solver::init::{Suspension, bed_for_phi0, state_from_rows, static_bed};
use crate::solver::layout::{Layout, NV, UF, US};
use crate::solver::stepper::{Stats, StepError, Stepper, StepperState, Trace, WorkSeconds};
use serde::{Deserialize, Serialize};

pub use crate::steady::{SteadyFlow, SteadyState, steady_flow, steady_state};

/// Format version of checkpoints: the crate version and a hash of the
/// build's sources (a checkpoint continues bit-identically only with the
/// build that wrote it).
pub const CHECKPOINT_VERSION: &str =
    concat!(env!("CARGO_PKG_VERSION"), "+", env!("DILATANT_SOURCE_HASH"));

/// The column of the settling stage (a single column in every case).
const SETTLED_COLUMN: usize = 0;

/// Why a run could not be carried out. A run that diverges is not an
/// error: it ends with [`Stop::Failed`] and its outputs so far.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// The case or checkpoint cannot be run as given (exit code 2).
    #[error("{0}")]
    BadInput(String),
    /// Reading or writing files failed (exit code 3).
    #[error("{0}")]
    Io(String),
}

/// The bed at the tilt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitialBed {
    pub phi_pl0: f64,
    /// The paper's φ0 (2.19): mean φ below `h0`; `None` if no cell has
    /// φ > φ_top.
    pub phi0: Option<f64>,
    /// The paper's h0: top face of the highest cell with φ > φ_top \[m\].
    pub h0: Option<f64>,
    /// The bed surface by the half-maximum definition \[m\].
    pub h_bed: Option<f64>,
    /// Mean φ below `h_bed`.
    pub phi_mean: Option<f64>,
    pub settle_steps: usize,
    pub settle_stats: Stats,
}

/// The driver's own progress through a run (checkpointed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    pub initial: InitialBed,
    pub scales: Scales,
    pub grain_volume_initial: f64,
    /// Rows at t = k × `time.sample_interval` written so far.
    pub samples: Vec<Sample>,
    /// Profiles at the requested times (and t = 0) written so far.
    pub profiles: Vec<Profile>,
    /// Along-slope rows at t = k × `time.field_interval` (grids other
    /// than the column), one per VTK field frame.
    #[serde(default)]
    pub slope: Vec<SlopeRow>,
    /// k of the next regular time-series row.
    pub next_sample: u64,
    pub next_profile: usize,
    pub next_checkpoint: f64,
    /// Warnings issued so far (printed once each).
    pub warnings: Vec<String>,
    /// Conditions already warned about (each warning is issued once).
    pub warned: Vec<String>,
    /// `time.end` of the last leg \[s\]: a resume may only extend it.
    pub t_end: f64,
    /// Wall-clock seconds of the earlier legs of this run.
    pub wall_seconds: f64,
    /// Of those: assembly, linear solves, sparse factorisations.
    #[serde(default)]
    pub work_seconds: WorkSeconds,
}

/// A resumable snapshot of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    pub version: String,
    /// The resolved case, as written to `case.resolved.toml`.
    pub case: String,
    /// Settling (before the tilt; no run state yet) or avalanche.
    pub stage: Stage,
    pub run: Option<RunState>,
    pub stepper: StepperState,
    /// Whether the run had reached its `time.end`.
    #[serde(default)]
    pub finished: bool,
}

/// What a run hands to its caller while it goes.
pub trait Observer: Send {
    /// A checkpoint to store: periodically, when a run stops early, and at
    /// its end (a finished run can be extended from it).
    fn checkpoint(&mut self, _c: &Checkpoint) -> Result<(), RunError> {
        Ok(())
    }
    /// Called after every accepted step (stage, time in the stage, its end, step).
    fn progress(&mut self, _stage: Stage, _t: f64, _t_end: f64, _dt: f64) {}
    /// A warning, issued once.
    fn warning(&mut self, _message: &str) {}
    /// The fields of a grid other than the column, frame `index` of the
    /// run at `times[index]` (`times`: every frame so far).
    fn fields(
        &mut self,
        _index: usize,
        _frame: &FieldFrame,
        _times: &[f64],
    ) -> Result<(), RunError> {
        Ok(())
    }
}

/// An observer that ignores everything.
pub struct Silent;
impl Observer for Silent {}

/// Stages of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stage {
    Settling,
    Avalanche,
}

/// Everything a finished (or stopped) run produced.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub initial: InitialBed,
    pub scales: Scales,
    /// The time series: rows at multiples of `time.sample_interval`, and at
    /// `time.end` if it is not one.
    pub samples: Vec<Sample>,
    /// Profiles at t = 0, the requested times and the end.
    pub profiles: Vec<Profile>,
    /// Along-slope rows (grids other than the column).
    pub slope: Vec<SlopeRow>,
    pub stats: Stats,
    pub grain_volume_initial: f64,
    pub grain_volume_final: f64,
    /// Set when the run stopped before `time.end`.
    pub stopped: Option<Stop>,
    /// The state at the end, or the last good state of a failed run.
    pub final_profile: Profile,
    /// That state's unknowns (layout of [`Layout`]).
    pub final_state: Vec<f64>,
    /// Its fields on the whole grid, for a box that stopped early (the
    /// profile above is one column only).
    pub failure_fields: Option<FieldFrame>,
    pub warnings: Vec<String>,
    /// Wall-clock seconds of the earlier legs (resumed runs).
    pub wall_seconds_before: f64,
    /// Of those: assembly, linear solves, sparse factorisations.
    pub work_seconds_before: WorkSeconds,
}

/// Why a run ended early.
#[derive(Clone, Debug, PartialEq)]
pub enum Stop {
    Interrupted { t: f64 },
    Failed { stage: Stage, error: StepError },
}

/// A case made ready to run.
pub struct Simulation {
    pub case: Case,
    pub closures: Closures,
    pub grid: Grid,
    /// The grid of the settling stage: the column with the y axis of
    /// `grid` (`grid` itself for a 1-D case). A box settles as this column,
    /// copied along x at the tilt (docs/NUMERICS.md §12).
    pub settle_grid: Grid,
    /// Developer diagnostics of the stepper.
    pub trace: Trace,
    /// Raised by a signal handler to stop at the next step.
    pub interrupt: Arc<AtomicBool>,
    /// φ_pl,0, found once.
    plastic_fraction: std::sync::OnceLock<Result<f64, String>>,
}

/// The state of a grid whose every column is the column state `x`
/// (`column`: one periodic cell in x). The x-face velocities on a wall are
/// zero. A grid with a flat z only.
pub fn tile_column(column: &Layout, x: &[f64], grid: &Layout) -> Vec<f64> {
    assert_eq!((column.nx, column.ny), (1, grid.ny));
    assert_eq!(grid.nv, NV, "tile_column fills a grid with a flat z");
    let mut out = vec![0.0; grid.len()];
    for j in 0..grid.ny {
        let from = &x[column.idx(0, j, 0)..column.idx(0, j, 0) + NV];
        for i in 0..grid.nx {
            let k = grid.idx(i, j, 0);
            out[k..k + NV].copy_from_slice(from);
            for var in [US, UF] {
                if grid.is_dummy(i, j, var) {
                    out[k + var] = 0.0;
                }
            }
        }
    }
    out
}

/// The decimal `v` is meant to be: `v` rounded to 12 significant digits
/// (k × 0.05 gives 0.15, not 0.15000000000000002).
pub fn decimal(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    format!("{v:.11e}").parse().unwrap_or(v)
}

/// Below this fraction of the half-maximum bed height h_bed(0), the
/// paper's h0 misses part of the bed, and the run warns.
const PAPER_H0_SHORT: f64 = 0.9;

impl Simulation {
    pub fn new(case: Case) -> Simulation {
        let closures = case.closures();
        let grid = case.grid();
        let settle_grid = if grid.is_column() {
            grid.clone()
        } else {
            grid.column_of(crate::case::COLUMN_WIDTH)
        };
        Simulation {
            case,
            closures,
            grid,
            settle_grid,
            trace: Trace::default(),
            interrupt: Arc::new(AtomicBool::new(false)),
            plastic_fraction: std::sync::OnceLock::new(),
        }
    }

    fn numerics(&self) -> &Numerics {
        &self.case.solver
    }

    /// The column diagnosed in the time series and profiles: the
    /// mid-length one (column 0 of the 1-D case).
    pub fn diagnosed_column(&self) -> usize {
        self.grid.nx() / 2
    }

    fn discretisation(&self, gravity: [f64; 2], dilatancy: bool) -> Discretisation {
        self.discretisation_on(self.grid.clone(), gravity, dilatancy)
    }

    fn discretisation_on(&self, grid: Grid, gravity: [f64; 2], dilatancy: bool) -> Discretisation {
        Discretisation::new(
            grid,
            self.closures.clone(),
            gravity,
            dilatancy,
            self.numerics(),
        )
    }

    /// φ_pl,0 of the case: given, or found from φ0 on the static bed.
    pub fn plastic_fraction(&self) -> Result<f64, String> {
        self.plastic_fraction
            .get_or_init(|| self.find_plastic_fraction())
            .clone()
    }

    fn find_plastic_fraction(&self) -> Result<f64, String> {
        let b = &self.case.bed;
        if let Some(phi_pl) = b.phi_pl0 {
            return Ok(phi_pl);
        }
        let phi0 = b.phi0.expect("validated: phi0 or phi_pl0");
        let dl = &self.case.dilatancy;
        bed_for_phi0(
            &self.settle_grid,
            &self.closures,
            phi0,
            b.grain_volume,
            self.case.physics.gravity,
            b.phi_top,
            (dl.phi_pl_min, dl.phi_pl_max),
        )
        .map(|(phi_pl, _)| phi_pl)
        .map_err(|(lo, hi)| {
            format!(
                "`bed.phi0`: {phi0} cannot be reached: with φ_pl,0 in \
                 [dilatancy.phi_pl_min, dilatancy.phi_pl_max] = [{}, {}] the settled bed has \
                 φ0 in [{lo:.5}, {hi:.5}]",
                dl.phi_pl_min, dl.phi_pl_max
            )
        })
    }

    /// Runs the case from the start to its end, an interrupt, or a failure.
    pub fn run(&self, observer: &mut dyn Observer) -> Result<Outcome, RunError> {
        self.run_from(observer, None)
    }

    /// The stepper of the avalanche stage positioned at the tilt, as a run
    /// starts it (the bed settled or static, copied along x for a box),
    /// with no outputs: for studies of the solver (`examples/`).
    pub fn stepper_at_tilt(&self) -> Result<Stepper, RunError> {
        match self.start(&mut Silent, None)? {
            Ok((stepper, _)) => Ok(stepper),
            Err(outcome) => Err(RunError::BadInput(format!(
                "the settling stage stopped: {:?}",
                outcome.stopped
            ))),
        }
    }

    /// The stepper of a stage with the case's numerics and trace.
    fn stepper(&self, disc: Discretisation, opts: Numerics, t: f64, x: Vec<f64>) -> Stepper {
        let mut s = Stepper::new(disc, opts, t, x);
        s.trace = self.trace.clone();
        s.set_interrupt(self.interrupt.clone());
        s
    }

    /// The initial bed and the stepper positioned at the tilt, or the
    /// outcome of a settling stage that was interrupted or failed.
    fn start(
        &self,
        observer: &mut dyn Observer,
        settled_so_far: Option<StepperState>,
    ) -> Result<Result<(Stepper, InitialBed), Outcome>, RunError> {
        let phi_pl0 = self.plastic_fraction().map_err(RunError::BadInput)?;
        let column = &self.settle_grid;
        let layout = Layout::new(column);
        let g = self.case.physics.gravity;
        let mut settle_stats = Stats::default();
        let settle_disc = self.discretisation_on(column.clone(), [0.0, -g], false);
        let rows = match self.case.bed.init {
            BedInit::Static => static_bed(
                column,
                &self.closures,
                phi_pl0,
                self.case.bed.grain_volume,
                g,
            ),
            BedInit::Settle => Suspension::MONTELLA2021.profile(column, self.case.bed.grain_volume),
        };
        let x0 = state_from_rows(&layout, &rows, phi_pl0);
        let settle_opts = Numerics {
            tolerance: self.case.bed.settle_tolerance,
            ..self.numerics().clone()
        };
        let mut stepper = self.stepper(settle_disc, settle_opts, 0.0, x0);
        if let Some(state) = settled_so_far {
            stepper.restore(state).map_err(RunError::BadInput)?;
        }
        if self.case.bed.init == BedInit::Settle {
            let t_end = self.case.bed.settle_time;
            let interval = self.case.time.checkpoint_interval;
            let mut next_checkpoint = (stepper.t / interval).floor() * interval + interval;
            while stepper.t < t_end {
                if self.interrupt.load(Ordering::Relaxed) {
                    observer.checkpoint(&self.settling_checkpoint(&stepper))?;
                    return Ok(Err(
                        self.stopped_while_settling(Stop::Interrupted { t: 0.0 }, &stepper)
                    ));
                }
                // The settling stage ends exactly at its length (its end
                // state is the bed at the tilt, not an output).
                if let Err(error) = stepper.step(t_end - stepper.t) {
                    observer.checkpoint(&self.settling_checkpoint(&stepper))?;
                    let stop = match error {
                        StepError::Interrupted { .. } => Stop::Interrupted { t: 0.0 },
                        error => Stop::Failed {
                            stage: Stage::Settling,
                            error,
                        },
                    };
                    return Ok(Err(self.stopped_while_settling(stop, &stepper)));
                }
                observer.progress(Stage::Settling, stepper.t, t_end, stepper.dt);
                if stepper.t >= next_checkpoint && stepper.t < t_end {
                    next_checkpoint += interval;
                    observer.checkpoint(&self.settling_checkpoint(&stepper))?;
                }
            }
            settle_stats = stepper.stats;
        }
        let phi = column_phi(&layout, &stepper.x, SETTLED_COLUMN);
        let paper = paper_bed(&self.grid.y, &phi, self.case.bed.phi_top);
        let primary = surface(&self.grid.y, &phi);
        let grains_below = |h: f64| {
            (0..self.grid.ny())
                .map(|j| {
                    let (lo, hi) = (self.grid.y.face(j), self.grid.y.face(j + 1));
                    phi[j] * (hi.min(h) - lo).max(0.0)
                })
                .sum::<f64>()
        };
        let initial = InitialBed {
            phi_pl0,
            phi0: paper.map(|(_, phi0)| phi0),
            h0: paper.map(|(h, _)| h),
            h_bed: primary.map(|s| s.h),
            phi_mean: primary.map(|s| grains_below(s.h) / s.h),
            settle_steps: settle_stats.steps,
            settle_stats,
        };
        // Tilt: keep every field, switch dilatancy on.
        let disc = self.discretisation(self.case.tilted_gravity(), self.case.dilatancy.enabled);
        if self.grid.is_column() {
            stepper.restart(disc, self.numerics().dt_initial);
            stepper.opts = self.numerics().clone();
            stepper.t = 0.0;
            stepper.stats = Stats::default();
            return Ok(Ok((stepper, initial)));
        }
        let x = tile_column(&layout, &stepper.x, &Layout::new(&self.grid));
        let mut stepper = self.stepper(disc, self.numerics().clone(), 0.0, x);
        stepper.dt = self.numerics().dt_initial;
        Ok(Ok((stepper, initial)))
    }

    fn settling_checkpoint(&self, stepper: &Stepper) -> Checkpoint {
        Checkpoint {
            version: CHECKPOINT_VERSION.into(),
            case: self.case.to_toml(),
            stage: Stage::Settling,
            run: None,
            stepper: stepper.state(),
            finished: false,
        }
    }

    /// The scales of a bed at the tilt: p* uses the paper's h0, or h_bed
    /// where the bed has no cell denser than φ_top.
    fn scales(&self, initial: &InitialBed) -> Scales {
        let p = &self.case.physics;
        let h = initial.h0.or(initial.h_bed).unwrap_or(f64::NAN);
        Scales {
            time: (p.d / p.gravity).sqrt(),
            velocity: (p.gravity * p.d).sqrt(),
            pressure: p.rho_f * p.gravity * h,
        }
    }

    fn diagnostics(
        &self,
        disc: &Discretisation,
        scales: Scales,
        initial: &InitialBed,
    ) -> Diagnostics {
        Diagnostics::new(disc, self.case.bed.phi_top, self.numerics().dry_phi, scales)
            .with_probe(initial.h0.or(initial.h_bed))
    }

    /// The time of regular time-series row k.
    fn sample_time(&self, k: u64) -> f64 {
        decimal(k as f64 * self.case.time.sample_interval)
    }

    /// Profile times: t = 0 and the requested times up to `time.end`.
    fn profile_times(&self) -> Vec<f64> {
        let t_end = self.case.time.end;
        let mut times: Vec<f64> = self.case.time.profiles.clone();
        times.push(0.0);
        times.retain(|&t| t <= t_end);
        times.sort_by(f64::total_cmp);
        times.dedup();
        times
    }

    /// Warnings about the case itself ([`Case::warnings`]).
    pub fn case_warnings(&self) -> Vec<String> {
        self.case.warnings()
    }

    /// Runs from the start, or from a checkpoint of this case (whose
    /// `time.end` may be extended).
    ///
    /// Off the column, where the assembly is parallel, the run goes on a
    /// thread of a pool of its own, as many threads as the global pool
    /// (all cores, or `RAYON_NUM_THREADS`): each parallel pass then starts
    /// on the run's thread at once, while the others are woken, and two
    /// runs side by side (a sweep's) never run inside each other's waits.
    pub fn run_from(
        &self,
        observer: &mut dyn Observer,
        resume: Option<Checkpoint>,
    ) -> Result<Outcome, RunError> {
        if self.grid.is_column() {
            return self.run_here(observer, resume);
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(rayon::current_num_threads())
            .build();
        match pool {
            Ok(pool) => pool.install(|| self.run_here(observer, resume)),
            // No threads to be had: the run assembles on this one.
            Err(_) => self.run_here(observer, resume),
        }
    }

    fn run_here(
        &self,
        observer: &mut dyn Observer,
        resume: Option<Checkpoint>,
    ) -> Result<Outcome, RunError> {
        let t_end = self.case.time.end;
        let settling = match &resume {
            Some(cp) if cp.stage == Stage::Settling => {
                self.accepts(cp)?;
                Some(cp.stepper.clone())
            }
            _ => None,
        };
        let resume = resume.filter(|cp| cp.stage == Stage::Avalanche);
        let (mut stepper, mut run) = match resume {
            None => {
                let (stepper, initial) = match self.start(observer, settling)? {
                    Ok(s) => s,
                    Err(stopped) => return Ok(stopped),
                };
                let scales = self.scales(&initial);
                let diag = self.diagnostics(&stepper.disc, scales, &initial);
                let mut run = RunState {
                    initial,
                    scales,
                    grain_volume_initial: diag.grain_volume(&stepper.x),
                    samples: Vec::new(),
                    profiles: Vec::new(),
                    slope: Vec::new(),
                    next_sample: 0,
                    next_profile: 0,
                    next_checkpoint: self.case.time.checkpoint_interval,
                    warnings: Vec::new(),
                    warned: Vec::new(),
                    t_end,
                    wall_seconds: 0.0,
                    work_seconds: WorkSeconds::default(),
                };
                for w in self.case_warnings() {
                    self.warn(observer, &mut run, &w.clone(), w);
                }
                if run.initial.h0.is_none() {
                    let msg = format!(
                        "the bed at the tilt has no cell with φ > bed.phi_top = {}: φ0 and h0 \
                         are empty, and p* is scaled by h_bed(0) instead of h0",
                        self.case.bed.phi_top
                    );
                    self.warn(observer, &mut run, "h0", msg);
                }
                if let (Some(h0), Some(h)) = (run.initial.h0, run.initial.h_bed)
                    && h0 < PAPER_H0_SHORT * h
                {
                    let msg = format!(
                        "the paper's h0 = {:.3} mm (the highest cell with φ > bed.phi_top = {}) \
                         is {:.0} % of the bed's height h_bed(0) = {:.3} mm: the bed's upper part \
                         is looser than φ_top, so φ0 and p* describe its lower part only",
                        h0 * 1e3,
                        self.case.bed.phi_top,
                        100.0 * h0 / h,
                        h * 1e3
                    );
                    self.warn(observer, &mut run, "h0 short", msg);
                }
                (stepper, run)
            }
            Some(cp) => {
                self.accepts(&cp)?;
                let run = cp.run.ok_or(RunError::BadInput(
                    "the avalanche checkpoint has no run state".into(),
                ))?;
                if t_end < run.t_end {
                    return Err(RunError::BadInput(format!(
                        "`time.end`: {t_end} s is before the end the run has already reached \
                         ({} s); a resume can only extend a run",
                        run.t_end
                    )));
                }
                let disc =
                    self.discretisation(self.case.tilted_gravity(), self.case.dilatancy.enabled);
                let x = cp.stepper.x.clone();
                let mut stepper = self.stepper(disc, self.numerics().clone(), cp.stepper.t, x);
                stepper.restore(cp.stepper).map_err(RunError::BadInput)?;
                (stepper, run)
            }
        };
        run.t_end = t_end;
        let diag = self.diagnostics(&stepper.disc, run.scales, &run.initial);
        let mut out = Emitter {
            ws: Workspace::new(&self.grid),
            buf: vec![0.0; stepper.x.len()],
            profile_times: self.profile_times(),
        };
        self.emit(&mut out, &diag, &stepper, &mut run, observer)?;
        let mut stopped = None;
        while stepper.t < t_end {
            if self.interrupt.load(Ordering::Relaxed) {
                stopped = Some(Stop::Interrupted { t: stepper.t });
                break;
            }
            if let Err(error) = stepper.step(f64::INFINITY) {
                stopped = Some(match error {
                    StepError::Interrupted { t } => Stop::Interrupted { t },
                    error => Stop::Failed {
                        stage: Stage::Avalanche,
                        error,
                    },
                });
                break;
            }
            observer.progress(Stage::Avalanche, stepper.t, t_end, stepper.dt);
            self.emit(&mut out, &diag, &stepper, &mut run, observer)?;
            if stepper.t < t_end && stepper.t >= run.next_checkpoint {
                while run.next_checkpoint <= stepper.t {
                    run.next_checkpoint += self.case.time.checkpoint_interval;
                }
                observer.checkpoint(&self.checkpoint(&stepper, &run, false))?;
            }
        }
        // The last good state (a stopped run), or the state past the end
        // from which a finished run can be extended.
        observer.checkpoint(&self.checkpoint(&stepper, &run, stopped.is_none()))?;
        let mut samples = run.samples;
        let mut profiles = run.profiles;
        let end = if stopped.is_none() { t_end } else { stepper.t };
        let x_end = out.state_at(&stepper, end).to_vec();
        let fields = stepper
            .disc
            .cell_fields(&x_end, &mut out.ws, 0..self.grid.ny());
        let state = State {
            t: end,
            x: &x_end,
            fields: &fields,
        };
        let final_profile = diag.profile(&state, self.diagnosed_column());
        let failure_fields =
            (stopped.is_some() && !self.grid.is_column()).then(|| diag.fields(&state));
        if stopped.is_none() {
            if samples.last().is_none_or(|s| s.t < t_end) {
                let (dt, steps) = (stepper.last_step(), stepper.stats.steps);
                samples.push(diag.sample(&state, self.diagnosed_column(), dt, steps));
            }
            if profiles.last().is_none_or(|p| p.t < t_end) {
                profiles.push(final_profile.clone());
            }
        }
        Ok(Outcome {
            initial: run.initial,
            scales: run.scales,
            samples,
            profiles,
            slope: run.slope,
            stats: stepper.stats,
            grain_volume_initial: run.grain_volume_initial,
            grain_volume_final: diag.grain_volume(&x_end),
            stopped,
            final_profile,
            final_state: x_end,
            failure_fields,
            warnings: run.warnings,
            wall_seconds_before: run.wall_seconds,
            work_seconds_before: run.work_seconds,
        })
    }

    /// Records and reports warning `message` about condition `key`, once.
    fn warn(&self, observer: &mut dyn Observer, run: &mut RunState, key: &str, message: String) {
        if run.warned.iter().any(|k| k == key) {
            return;
        }
        run.warned.push(key.to_string());
        observer.warning(&message);
        run.warnings.push(message);
    }

    /// Warns when a definition of the bed surface finds no cell.
    fn watch(&self, observer: &mut dyn Observer, run: &mut RunState, s: &Sample) {
        if s.h_bed_paper.is_none() {
            let msg = format!(
                "t = {} s: no cell has φ > bed.phi_top = {} (the bed has dilated below it): \
                 h_bed_paper and u_surf_paper are empty while this lasts; h_bed and u_surf \
                 are not affected",
                s.t, self.case.bed.phi_top
            );
            self.warn(observer, run, "paper surface", msg);
        }
        if s.u_surf_sedfoam.is_none() {
            let msg = format!(
                "t = {} s: the bottom cell has φ < 0.54 (SedFoam's surface test finds no bed): \
                 u_surf_sedfoam is empty while this lasts",
                s.t
            );
            self.warn(observer, run, "sedfoam surface", msg);
        }
        if s.h_bed.is_none() {
            let msg = format!("t = {} s: the column holds no grains", s.t);
            self.warn(observer, run, "no grains", msg);
        }
    }

    /// Writes every output due up to the stepper's time (and the end).
    fn emit(
        &self,
        out: &mut Emitter,
        diag: &Diagnostics,
        stepper: &Stepper,
        run: &mut RunState,
        observer: &mut dyn Observer,
    ) -> Result<(), RunError> {
        let reach = stepper.t.min(self.case.time.end);
        loop {
            let t = self.sample_time(run.next_sample);
            if t > reach {
                break;
            }
            let x = out.state_at(stepper, t).to_vec();
            // The fields a sample reads: the rows up to just above the bed.
            let rows = 0..diag.rows_below_surface(&x, self.diagnosed_column());
            let fields = stepper.disc.cell_fields(&x, &mut out.ws, rows);
            let state = State {
                t,
                x: &x,
                fields: &fields,
            };
            let s = diag.sample(
                &state,
                self.diagnosed_column(),
                stepper.last_step(),
                stepper.stats.steps,
            );
            self.watch(observer, run, &s);
            run.samples.push(s);
            run.next_sample += 1;
        }
        while let Some(&t) = out.profile_times.get(run.next_profile) {
            if t > reach {
                break;
            }
            let (x, fields) = out.whole_state(stepper, t);
            let state = State {
                t,
                x: &x,
                fields: &fields,
            };
            run.profiles
                .push(diag.profile(&state, self.diagnosed_column()));
            run.next_profile += 1;
        }
        if self.grid.is_column() {
            return Ok(());
        }
        loop {
            let index = run.slope.len();
            let t = decimal(index as f64 * self.case.time.field_interval);
            if t > reach {
                break;
            }
            let (x, fields) = out.whole_state(stepper, t);
            let state = State {
                t,
                x: &x,
                fields: &fields,
            };
            let h_ref = run.initial.h_bed.unwrap_or(f64::NAN);
            run.slope.push(diag.slope_row(t, &x, h_ref));
            let times: Vec<f64> = run.slope.iter().map(|r| r.t).collect();
            observer.fields(index, &diag.fields(&state), &times)?;
        }
        Ok(())
    }

    fn checkpoint(&self, stepper: &Stepper, run: &RunState, finished: bool) -> Checkpoint {
        Checkpoint {
            version: CHECKPOINT_VERSION.into(),
            case: self.case.to_toml(),
            stage: Stage::Avalanche,
            run: Some(run.clone()),
            stepper: stepper.state(),
            finished,
        }
    }

    /// The outcome of a run stopped before the tilt.
    fn stopped_while_settling(&self, stop: Stop, stepper: &Stepper) -> Outcome {
        let initial = InitialBed {
            phi_pl0: self.plastic_fraction().unwrap_or(f64::NAN),
            phi0: None,
            h0: None,
            h_bed: None,
            phi_mean: None,
            settle_steps: stepper.stats.steps,
            settle_stats: stepper.stats,
        };
        let scales = self.scales(&initial);
        let diag = self.diagnostics(&stepper.disc, scales, &initial);
        let fields = stepper.disc.cell_fields(
            &stepper.x,
            &mut Workspace::new(&self.settle_grid),
            0..self.grid.ny(),
        );
        let state = State {
            t: stepper.t,
            x: &stepper.x,
            fields: &fields,
        };
        Outcome {
            initial,
            scales,
            samples: Vec::new(),
            profiles: Vec::new(),
            slope: Vec::new(),
            stats: Stats::default(),
            grain_volume_initial: f64::NAN,
            grain_volume_final: f64::NAN,
            stopped: Some(stop),
            final_profile: diag.profile(&state, SETTLED_COLUMN),
            final_state: stepper.x.clone(),
            failure_fields: None,
            warnings: Vec::new(),
            wall_seconds_before: 0.0,
            work_seconds_before: WorkSeconds::default(),
        }
    }

    /// Refuses a checkpoint of another case or build. The cases may differ
    /// in `time.end` (a resume that extends the run) and in the description
    /// that names it.
    fn accepts(&self, cp: &Checkpoint) -> Result<(), RunError> {
        if cp.version != CHECKPOINT_VERSION {
            return Err(RunError::BadInput(format!(
                "the checkpoint was written by dilatant {} (this is {CHECKPOINT_VERSION}); \
                 rerun the case from the start",
                cp.version
            )));
        }
        let same = Case::parse(&cp.case, "checkpoint", "checkpoint", &[])
            .map(|mut c| {
                c.time.end = self.case.time.end;
                c.description.clone_from(&self.case.description);
                c.to_toml() == self.case.to_toml()
            })
            .unwrap_or(false);
        if !same {
            return Err(RunError::BadInput(
                "the checkpoint belongs to a different case (its resolved case differs \
                 from this one in more than time.end); resume with the case stored in the \
                 checkpoint"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Closed-form steady surface velocity of docs/MODEL.md §8 [m/s].
    pub fn steady_surface_velocity(&self) -> Option<SteadyState> {
        steady_state(
            &self.closures,
            self.case.physics.slope_deg,
            self.case.physics.gravity,
            self.case.bed.grain_volume,
        )
    }

    /// Steady flow in this column (top wall, φ_pl clip; `crate::steady`);
    /// `None` below yield or on a grid that is not a single column.
    pub fn steady_column_flow(&self) -> Option<SteadyFlow> {
        if !self.grid.is_column() {
            return None;
        }
        steady_flow(
            &self.closures,
            self.case.physics.slope_deg,
            self.case.physics.gravity,
            self.case.bed.grain_volume,
            Some(self.case.mesh.height),
            2000,
        )
    }
}

/// Scratch memory of the output evaluation.
struct Emitter {
    ws: Workspace,
    buf: Vec<f64>,
    profile_times: Vec<f64>,
}

impl Emitter {
    /// The state at time `t` within the stepper's last step.
    fn state_at<'a>(&'a mut self, stepper: &'a Stepper, t: f64) -> &'a [f64] {
        if t == stepper.t {
            &stepper.x
        } else {
            stepper.interpolate(t, &mut self.buf);
            &self.buf
        }
    }

    /// The state at time `t` and its cell fields in every row.
    fn whole_state(&mut self, stepper: &Stepper, t: f64) -> (Vec<f64>, CellFields) {
        let x = self.state_at(stepper, t).to_vec();
        let rows = 0..stepper.disc.grid.ny();
        let fields = stepper.disc.cell_fields(&x, &mut self.ws, rows);
        (x, fields)
    }
}
