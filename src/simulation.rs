//! One run of a case: initial bed, settling or static start, tilt,
//! avalanche, diagnostics. No file I/O here (see [`crate::output`]); the
//! caller sees progress through [`Observer`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::case::{BedInit, Case};
use crate::closures::Closures;
use crate::mesh::Grid;
use crate::solver::discretisation::Discretisation;
use crate::solver::init::{
    Suspension, bed_for_phi0, bed_height_and_phi, state_from_rows, static_bed,
};
use crate::solver::layout::{Layout, P, P_SS, PHI, PHI_PL, UF, US, VF, VS};
use crate::solver::stepper::{Stats, StepError, Stepper, StepperOptions, StepperState};
use serde::{Deserialize, Serialize};

pub use crate::steady::{SteadyFlow, SteadyState, steady_flow, steady_state};

/// Width of the periodic column [m] (any value: nothing varies along x).
const COLUMN_WIDTH: f64 = 3e-4;
/// Drag floor of the discretisation [kg m^-3 s^-1] (docs/NUMERICS.md §3).
const BETA_FLOOR: f64 = 1.0;
/// SedFoam's surface-velocity definition: first cell with φ below this.
pub const SEDFOAM_SURFACE_PHI: f64 = 0.54;
/// SedFoam's basal-pressure probe: this cell row (the 5th).
pub const SEDFOAM_BASAL_CELL: usize = 4;

/// Scales of MODEL.md §7.
#[derive(Clone, Copy, Debug)]
pub struct Scales {
    /// sqrt(d/|g|) \[s\].
    pub time: f64,
    /// sqrt(|g| d) [m/s].
    pub velocity: f64,
    /// ρf |g| h0 \[Pa\].
    pub pressure: f64,
}

/// One row of the time series.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time after the tilt \[s\].
    pub t: f64,
    pub t_star: f64,
    pub u_surf: f64,
    pub u_surf_star: f64,
    /// SedFoam script's definition (first cell with φ < 0.54).
    pub u_surf_sedfoam: f64,
    pub p_bottom: f64,
    pub p_bottom_star: f64,
    /// p in the 5th cell (SedFoam's probe).
    pub p_bottom_cell5: f64,
    pub h_bed: f64,
    pub phi_mean: f64,
    pub iv_mean: f64,
    pub grain_volume: f64,
    pub dt: f64,
    pub steps: usize,
}

/// Profiles of one state at cell centres.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    pub t: f64,
    pub t_star: f64,
    pub y: Vec<f64>,
    pub phi: Vec<f64>,
    pub phi_pl: Vec<f64>,
    pub us_x: Vec<f64>,
    pub us_y: Vec<f64>,
    pub uf_x: Vec<f64>,
    pub uf_y: Vec<f64>,
    pub p: Vec<f64>,
    pub p_particle: Vec<f64>,
    pub p_contact: Vec<f64>,
    pub p_shear: Vec<f64>,
    /// P - φ Δρ |g| cos θ (h0 - y), the excess particle pressure.
    pub p_particle_excess: Vec<f64>,
    pub iv: Vec<f64>,
    pub delta: Vec<f64>,
}

/// The bed at the tilt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitialBed {
    pub phi_pl0: f64,
    pub phi0: f64,
    pub h0: f64,
    pub settle_steps: usize,
    pub settle_stats: Stats,
}

/// Format version of checkpoints: the crate version (a checkpoint is only
/// guaranteed to continue bit-identically with the build that wrote it).
pub const CHECKPOINT_VERSION: &str = env!("CARGO_PKG_VERSION");

/// The driver's own progress through a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    pub initial: InitialBed,
    pub grain_volume_initial: f64,
    pub samples: Vec<Sample>,
    pub profiles: Vec<Profile>,
    pub next_profile: usize,
    pub last_sample_t: f64,
    pub next_checkpoint: f64,
}

/// A resumable snapshot of an avalanche stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    pub version: String,
    /// The resolved case, as written to `case.resolved.toml`.
    pub case: String,
    /// Settling (before the tilt; no run state yet) or avalanche.
    pub stage: Stage,
    pub run: Option<RunState>,
    pub stepper: StepperState,
}

/// What a run hands to its observer.
pub trait Observer {
    /// A checkpoint to store (periodically, and when a run stops early).
    fn checkpoint(&mut self, _c: &Checkpoint) -> Result<(), String> {
        Ok(())
    }
    /// Called after every accepted step (stage, time in the stage, step).
    fn progress(&mut self, _stage: Stage, _t: f64, _t_end: f64, _dt: f64) {}
    /// A new time-series row.
    fn sample(&mut self, _s: &Sample) {}
    /// A new profile.
    fn profile(&mut self, _p: &Profile) {}
}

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
    pub samples: Vec<Sample>,
    pub profiles: Vec<Profile>,
    pub stats: Stats,
    pub grain_volume_initial: f64,
    pub grain_volume_final: f64,
    /// Set when the run stopped before `time.end`.
    pub stopped: Option<Stop>,
    /// Final state (for dumps).
    pub final_profile: Profile,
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
    pub scales: Scales,
    /// Raised by a signal handler to stop at the next step.
    pub interrupt: Arc<AtomicBool>,
    /// φ_pl,0, found once.
    plastic_fraction: std::sync::OnceLock<Result<f64, String>>,
}

impl Simulation {
    pub fn new(case: Case) -> Simulation {
        let closures = case.closures();
        let grid = Grid::column(
            case.mesh.cells_y,
            case.mesh.height,
            case.mesh.grading,
            COLUMN_WIDTH,
        );
        let g = case.physics.gravity;
        let d = case.physics.d;
        let h0_guess = case.bed.grain_volume / 0.58;
        let scales = Scales {
            time: (d / g).sqrt(),
            velocity: (g * d).sqrt(),
            pressure: case.physics.rho_f * g * h0_guess,
        };
        Simulation {
            case,
            closures,
            grid,
            scales,
            interrupt: Arc::new(AtomicBool::new(false)),
            plastic_fraction: std::sync::OnceLock::new(),
        }
    }

    fn stepper_options(&self) -> StepperOptions {
        let s = &self.case.solver;
        StepperOptions {
            tolerance: s.tolerance,
            dt_max: s.dt_max,
            dt_initial: s.dt_initial,
            dt_min: s.dt_min,
            newton_max_iter: s.newton_max_iter,
            newton_fraction: s.newton_fraction,
            reuse_clear_fluid: s.reuse_clear_fluid,
            ..StepperOptions::default()
        }
    }

    fn discretisation(&self, gravity: [f64; 2], dilatancy: bool) -> Discretisation {
        Discretisation::new(
            self.grid.clone(),
            self.closures.clone(),
            gravity,
            dilatancy,
            BETA_FLOOR,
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
            &self.grid,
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
    pub fn run(&self, observer: &mut dyn Observer) -> Result<Outcome, String> {
        self.run_from(observer, None)
    }

    /// The initial bed and the stepper positioned at the tilt.
    /// `Ok(None)`: interrupted while settling (a checkpoint was written).
    fn start(
        &self,
        observer: &mut dyn Observer,
        settled_so_far: Option<StepperState>,
    ) -> Result<Option<(Stepper, InitialBed, f64)>, String> {
        let phi_pl0 = self.plastic_fraction()?;
        let layout = Layout::new(&self.grid);
        let g = self.case.physics.gravity;
        let mut settle_stats = Stats::default();
        let settle_disc = self.discretisation([0.0, -g], false);
        let x0 = match self.case.bed.init {
            BedInit::Static => {
                let rows = static_bed(
                    &self.grid,
                    &self.closures,
                    phi_pl0,
                    self.case.bed.grain_volume,
                    g,
                );
                state_from_rows(&layout, &rows, phi_pl0)
            }
            BedInit::Settle => {
                let rows = Suspension::MONTELLA2021.profile(&self.grid, self.case.bed.grain_volume);
                state_from_rows(&layout, &rows, phi_pl0)
            }
        };
        let settle_opts = StepperOptions {
            tolerance: self.case.bed.settle_tolerance,
            ..self.stepper_options()
        };
        let mut stepper = Stepper::new(settle_disc, settle_opts, 0.0, x0);
        if let Some(state) = settled_so_far {
            stepper.restore(state)?;
        }
        if self.case.bed.init == BedInit::Settle {
            let t_end = self.case.bed.settle_time;
            let interval = self.case.time.checkpoint_interval;
            let mut next_checkpoint = (stepper.t / interval).floor() * interval + interval;
            while stepper.t < t_end {
                if self.interrupt.load(Ordering::Relaxed) {
                    observer.checkpoint(&self.settling_checkpoint(&stepper))?;
                    return Ok(None);
                }
                if let Err(e) = stepper.step(t_end - stepper.t) {
                    observer.checkpoint(&self.settling_checkpoint(&stepper))?;
                    return Err(format!("settling stage failed: {e}"));
                }
                observer.progress(Stage::Settling, stepper.t, t_end, stepper.dt);
                if stepper.t >= next_checkpoint && stepper.t < t_end {
                    next_checkpoint += interval;
                    observer.checkpoint(&self.settling_checkpoint(&stepper))?;
                }
            }
            settle_stats = stepper.stats;
        }
        let phi_rows = column(&layout, &stepper.x, PHI);
        let (h0, phi0) = bed_height_and_phi(&self.grid, &phi_rows, self.case.bed.phi_top);
        let initial = InitialBed {
            phi_pl0,
            phi0,
            h0,
            settle_steps: settle_stats.steps,
            settle_stats,
        };
        let grain_volume_initial = self.grain_volume(&stepper.x);
        // Tilt: keep every field, switch dilatancy on.
        let disc = self.discretisation(self.case.tilted_gravity(), self.case.dilatancy.enabled);
        stepper.restart(disc, self.case.solver.dt_initial);
        stepper.opts = self.stepper_options();
        stepper.t = 0.0;
        stepper.stats = Stats::default();
        Ok(Some((stepper, initial, grain_volume_initial)))
    }

    fn settling_checkpoint(&self, stepper: &Stepper) -> Checkpoint {
        Checkpoint {
            version: CHECKPOINT_VERSION.into(),
            case: self.case.to_toml(),
            stage: Stage::Settling,
            run: None,
            stepper: stepper.state(),
        }
    }

    /// Runs from the start, or from a checkpoint of this case.
    pub fn run_from(
        &self,
        observer: &mut dyn Observer,
        resume: Option<Checkpoint>,
    ) -> Result<Outcome, String> {
        let t_end = self.case.time.end;
        let mut profile_times: Vec<f64> = self.case.time.profiles.clone();
        profile_times.retain(|&t| t <= t_end);
        profile_times.sort_by(f64::total_cmp);
        profile_times.dedup();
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
                let Some((stepper, initial, grain_volume_initial)) =
                    self.start(observer, settling)?
                else {
                    return Ok(self.stopped_while_settling());
                };
                let h0 = initial.h0;
                let mut run = RunState {
                    initial,
                    grain_volume_initial,
                    samples: Vec::new(),
                    profiles: Vec::new(),
                    next_profile: 0,
                    last_sample_t: 0.0,
                    next_checkpoint: self.case.time.checkpoint_interval,
                };
                let first = self.sample(&stepper, h0);
                observer.sample(&first);
                run.samples.push(first);
                while run.next_profile < profile_times.len()
                    && profile_times[run.next_profile] <= 0.0
                {
                    let p = self.profile(&stepper.x, 0.0, h0);
                    observer.profile(&p);
                    run.profiles.push(p);
                    run.next_profile += 1;
                }
                (stepper, run)
            }
            Some(cp) => {
                self.accepts(&cp)?;
                let run = cp.run.ok_or("the avalanche checkpoint has no run state")?;
                let disc =
                    self.discretisation(self.case.tilted_gravity(), self.case.dilatancy.enabled);
                let x = cp.stepper.x.clone();
                let mut stepper = Stepper::new(disc, self.stepper_options(), cp.stepper.t, x);
                stepper.restore(cp.stepper)?;
                (stepper, run)
            }
        };
        let h0 = run.initial.h0;
        let mut stopped = None;
        while stepper.t < t_end * (1.0 - 1e-14) {
            if self.interrupt.load(Ordering::Relaxed) {
                stopped = Some(Stop::Interrupted { t: stepper.t });
                break;
            }
            let target = profile_times
                .get(run.next_profile)
                .copied()
                .unwrap_or(t_end);
            if let Err(error) = stepper.step(target - stepper.t) {
                stopped = Some(Stop::Failed {
                    stage: Stage::Avalanche,
                    error,
                });
                break;
            }
            observer.progress(Stage::Avalanche, stepper.t, t_end, stepper.dt);
            let at_profile = run.next_profile < profile_times.len()
                && stepper.t >= profile_times[run.next_profile] * (1.0 - 1e-12);
            if at_profile {
                let p = self.profile(&stepper.x, stepper.t, h0);
                observer.profile(&p);
                run.profiles.push(p);
                run.next_profile += 1;
            }
            let finished = stepper.t >= t_end * (1.0 - 1e-14);
            if finished
                || at_profile
                || stepper.t - run.last_sample_t >= self.case.time.sample_interval
            {
                let s = self.sample(&stepper, h0);
                observer.sample(&s);
                run.samples.push(s);
                run.last_sample_t = stepper.t;
            }
            if !finished && stepper.t >= run.next_checkpoint {
                while run.next_checkpoint <= stepper.t {
                    run.next_checkpoint += self.case.time.checkpoint_interval;
                }
                observer.checkpoint(&self.checkpoint(&stepper, &run))?;
            }
        }
        if stopped.is_some() {
            // The last good state, before any sample of it is added, so that
            // a resumed run continues exactly as an uninterrupted one.
            observer.checkpoint(&self.checkpoint(&stepper, &run))?;
        }
        let mut samples = run.samples;
        let mut profiles = run.profiles;
        if samples.last().is_some_and(|s| s.t < stepper.t) {
            let s = self.sample(&stepper, h0);
            observer.sample(&s);
            samples.push(s);
        }
        let final_profile = self.profile(&stepper.x, stepper.t, h0);
        if profiles.last().is_none_or(|p| p.t < stepper.t) {
            observer.profile(&final_profile);
            profiles.push(final_profile.clone());
        }
        Ok(Outcome {
            initial: run.initial,
            samples,
            profiles,
            stats: stepper.stats,
            grain_volume_initial: run.grain_volume_initial,
            grain_volume_final: self.grain_volume(&stepper.x),
            stopped,
            final_profile,
        })
    }

    fn checkpoint(&self, stepper: &Stepper, run: &RunState) -> Checkpoint {
        Checkpoint {
            version: CHECKPOINT_VERSION.into(),
            case: self.case.to_toml(),
            stage: Stage::Avalanche,
            run: Some(run.clone()),
            stepper: stepper.state(),
        }
    }

    /// The outcome of a run interrupted before the tilt.
    fn stopped_while_settling(&self) -> Outcome {
        let nan = f64::NAN;
        Outcome {
            initial: InitialBed {
                phi_pl0: self.plastic_fraction().unwrap_or(nan),
                phi0: nan,
                h0: nan,
                settle_steps: 0,
                settle_stats: Stats::default(),
            },
            samples: Vec::new(),
            profiles: Vec::new(),
            stats: Stats::default(),
            grain_volume_initial: nan,
            grain_volume_final: nan,
            stopped: Some(Stop::Interrupted { t: 0.0 }),
            final_profile: Profile::default(),
        }
    }

    /// Refuses a checkpoint of another case or version.
    fn accepts(&self, cp: &Checkpoint) -> Result<(), String> {
        if cp.version != CHECKPOINT_VERSION {
            return Err(format!(
                "the checkpoint was written by dilatant {} (this is {CHECKPOINT_VERSION}); \
                 rerun the case from the start",
                cp.version
            ));
        }
        if cp.case != self.case.to_toml() {
            return Err(
                "the checkpoint belongs to a different case (its resolved case differs \
                        from this one); resume with the case stored in the checkpoint"
                    .into(),
            );
        }
        Ok(())
    }

    /// ∫φ dy \[m\].
    pub fn grain_volume(&self, x: &[f64]) -> f64 {
        let l = Layout::new(&self.grid);
        (0..self.grid.ny())
            .map(|j| x[l.idx(0, j, PHI)] * self.grid.y.width(j))
            .sum()
    }

    fn sample(&self, stepper: &Stepper, h0: f64) -> Sample {
        let x = &stepper.x;
        let l = stepper.disc.layout;
        let ny = self.grid.ny();
        let phi = column(&l, x, PHI);
        let phi_top = self.case.bed.phi_top;
        let (h_bed, phi_mean) = bed_height_and_phi(&self.grid, &phi, phi_top);
        let surface = (0..ny).rev().find(|&j| phi[j] > phi_top).unwrap_or(0);
        let sedfoam_surface = (0..ny)
            .find(|&j| phi[j] < SEDFOAM_SURFACE_PHI)
            .unwrap_or(ny - 1);
        let u_surf = x[l.idx(0, surface, US)];
        let prof = self.profile(x, stepper.t, h0);
        let (mut iv_sum, mut depth) = (0.0, 0.0);
        for j in 0..=surface {
            let w = self.grid.y.width(j);
            iv_sum += prof.iv[j] * w;
            depth += w;
        }
        let p_bottom = x[l.idx(0, 0, P)];
        Sample {
            t: stepper.t,
            t_star: stepper.t / self.scales.time,
            u_surf,
            u_surf_star: u_surf / self.scales.velocity,
            u_surf_sedfoam: x[l.idx(0, sedfoam_surface, US)],
            p_bottom,
            p_bottom_star: p_bottom / (self.case.physics.rho_f * self.case.physics.gravity * h0),
            p_bottom_cell5: x[l.idx(0, SEDFOAM_BASAL_CELL.min(ny - 1), P)],
            h_bed,
            phi_mean,
            iv_mean: if depth > 0.0 { iv_sum / depth } else { 0.0 },
            grain_volume: self.grain_volume(x),
            dt: stepper.dt,
            steps: stepper.stats.steps,
        }
    }

    /// Cell-centre profiles of state `x` at time `t` after the tilt.
    ///
    /// ‖D^s‖ at a centre uses the centred difference of u^s_x and the
    /// face difference of u^s_y (walls: no slip), the same norm as the solver.
    pub fn profile(&self, x: &[f64], t: f64, h0: f64) -> Profile {
        let l = Layout::new(&self.grid);
        let c = &self.closures;
        let ny = self.grid.ny();
        let y: Vec<f64> = (0..ny).map(|j| self.grid.y.centre(j)).collect();
        let us = column(&l, x, US);
        let face_v = |var: usize, j: usize| -> f64 {
            // Velocity on face j (bottom of cell j); walls are zero.
            if j == 0 || j >= ny {
                0.0
            } else {
                x[l.idx(0, j - 1, var)]
            }
        };
        let g_normal = -self.case.tilted_gravity()[1];
        let mut p = Profile {
            t,
            t_star: t / self.scales.time,
            y: y.clone(),
            ..Profile::default()
        };
        for j in 0..ny {
            let phi = x[l.idx(0, j, PHI)];
            let phi_pl = x[l.idx(0, j, PHI_PL)];
            let pc = c.contact_pressure(phi, phi_pl).value;
            let pss = x[l.idx(0, j, P_SS)];
            let pp = (pc + pss).max(c.p_min);
            let below = if j == 0 { 0.0 } else { us[j - 1] };
            let y_below = if j == 0 { 0.0 } else { y[j - 1] };
            let (above, y_above) = if j + 1 < ny {
                (us[j + 1], y[j + 1])
            } else {
                (0.0, self.grid.y.face(ny))
            };
            let dudy = (above - below) / (y_above - y_below);
            let dvdy = (face_v(VS, j + 1) - face_v(VS, j)) / self.grid.y.width(j);
            let strain = crate::closures::strain::norm(c.strain_rate, 0.0, dvdy, 0.5 * dudy).value;
            let delta = c
                .dilatancy
                .delta(&c.rheology, c.material.eta_f(), phi, strain, pp);
            p.phi.push(phi);
            p.phi_pl.push(phi_pl);
            p.us_x.push(us[j]);
            p.us_y.push(0.5 * (face_v(VS, j) + face_v(VS, j + 1)));
            p.uf_x.push(x[l.idx(0, j, UF)]);
            p.uf_y.push(0.5 * (face_v(VF, j) + face_v(VF, j + 1)));
            p.p.push(x[l.idx(0, j, P)]);
            p.p_particle.push(pp);
            p.p_contact.push(pc);
            p.p_shear.push(pss);
            let weight = phi * c.material.delta_rho() * g_normal * (h0 - y[j]).max(0.0);
            p.p_particle_excess.push(pp - weight);
            p.iv.push(c.viscous_number(strain, pp));
            p.delta.push(delta.value);
        }
        p
    }

    /// Closed-form steady surface velocity of MODEL.md §9 [m/s].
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

/// One variable of the single column, by row.
pub fn column(l: &Layout, x: &[f64], var: usize) -> Vec<f64> {
    (0..l.ny).map(|j| x[l.idx(0, j, var)]).collect()
}
