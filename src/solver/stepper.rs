//! Variable-step BDF2 with Newton iterations and local error control.
//!
//! Step n → n+1 of size h with ω = h / h_prev solves, fully implicitly,
//!   c0 x_{n+1} + hist = F(x_{n+1}),
//!   c0 = (1+2ω)/((1+ω) h),  hist = [-(1+ω) x_n + ω²/(1+ω) x_{n-1}] / h,
//! (backward Euler c0 = 1/h, hist = -x_n/h on the first step of a stage).
//! Newton starts from the polynomial extrapolation x^P of the last three
//! states; the local error is estimated from the predictor–corrector
//! difference (Milne's device, derived in docs/NUMERICS.md §5):
//!   e ≈ A/(A+H) (x - x^P),  A = h(1+ω)/(1+2ω),  H = h + h_prev + h_prev2,
//! measured in a weighted RMS norm, and the next step is
//! h ← h · clamp(0.9 ‖e‖^{-1/3}, 0.2, ω_max).

use super::discretisation::{Bdf, Discretisation, Workspace};
use super::layout::{CellName, Layout, NV, NV_3D, P, P_SS, PHI, PHI_PL, UF, US, VF, VS, WF, WS};
use super::lin::NoJacobian;
use crate::linalg::{BlockBanded, LinearError, LinearSolver, Method, SparseLu, SparseState};
use crate::mesh::Grid;
use crate::numerics::{Linear, Numerics};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Developer diagnostics printed to stderr while stepping (they change
/// nothing): `dilatant run --trace newton=T,cells,error,fail,linear`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    /// Every Newton iteration from this simulated time on.
    pub newton_from: Option<f64>,
    /// With the Newton trace, the cells around the largest update.
    pub cells: bool,
    /// The local error and its largest component of every attempt.
    pub error: bool,
    /// Every failed Newton attempt.
    pub fail: bool,
    /// The linear work of every step, its rejected attempts included:
    /// Newton and GMRES iterations, fallbacks (GMRES solves that missed
    /// their tolerance: a failed sweep, or a system of a spell its kept
    /// factors did not solve) and factorisations.
    pub linear: bool,
}

impl Trace {
    /// Parses a comma-separated list: `newton[=T]`, `cells`, `error`, `fail`,
    /// `linear`.
    pub fn parse(spec: &str) -> Result<Trace, String> {
        let mut t = Trace::default();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match item.split_once('=') {
                Some(("newton", v)) => {
                    let from = v
                        .parse::<f64>()
                        .map_err(|_| format!("--trace: `newton={v}`: the time must be a number"))?;
                    t.newton_from = Some(from);
                }
                None if item == "newton" => t.newton_from = Some(0.0),
                None if item == "cells" => t.cells = true,
                None if item == "error" => t.error = true,
                None if item == "fail" => t.fail = true,
                None if item == "linear" => t.linear = true,
                _ => {
                    return Err(format!(
                        "--trace: unknown item `{item}`; valid: newton[=T], cells, error, fail, linear"
                    ));
                }
            }
        }
        Ok(t)
    }
}

/// Grain-free rows just above the last row with grains that are still
/// assembled and factored at every Newton iteration.
const EMPTY_ROWS_ACTIVE: usize = 2;

/// Row-equilibrated residual norm, the line-search merit function.
fn merit(r: &[f64], scale: &[f64]) -> f64 {
    r.iter()
        .zip(scale)
        .map(|(a, s)| (a * s) * (a * s))
        .sum::<f64>()
        .sqrt()
}

/// Nanoseconds since `clock` (saturating: a run would need 584 years).
fn elapsed_ns(clock: Instant) -> u64 {
    u64::try_from(clock.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// Counters for reports and budgets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Stats {
    pub steps: usize,
    pub rejected_error: usize,
    pub rejected_newton: usize,
    pub newton_iterations: usize,
    pub jacobians: usize,
    /// Residual-only assemblies (line-search trials).
    #[serde(default)]
    pub residuals: usize,
    /// Line-search trials assembled over a window of rows only.
    #[serde(default)]
    pub window_residuals: usize,
    /// Of `jacobians`, those assembled below kept clear-fluid rows only.
    #[serde(default)]
    pub partial_jacobians: usize,
    /// Attempts whose kept rows took grains during the iterations (and
    /// were assembled and factored in full again from then on).
    #[serde(default)]
    pub unfrozen: usize,
    /// Times the rescue mode raised its level.
    pub rescues: usize,
    /// Sparse path only (0 on the column's banded path): numeric LU
    /// factorisations, GMRES iterations, and GMRES solves that missed
    /// their tolerance and were solved directly.
    #[serde(default)]
    pub factorisations: usize,
    #[serde(default)]
    pub krylov_iterations: usize,
    #[serde(default)]
    pub krylov_fallbacks: usize,
    /// Cells emptied of a drifted negative content on acceptance (the
    /// deficit taken from the cells with grains).
    #[serde(default)]
    pub refilled_cells: usize,
    /// Wall time in nanoseconds: residual and Jacobian assembly, linear
    /// solves (factorisations included), and of these the sparse numeric
    /// factorisations (0 on the column, whose banded solve factors as it
    /// goes). Not part of any result, nor of the stepper's checkpointed
    /// state: a resumed stepper counts its own leg, and the run's state
    /// keeps the earlier legs' ([`WorkSeconds`]).
    #[serde(skip)]
    pub assembly_ns: u64,
    #[serde(skip)]
    pub linear_ns: u64,
    #[serde(skip)]
    pub factorisation_ns: u64,
}

impl Stats {
    /// The work counters alone, the wall times zeroed: what is the same
    /// between two runs of one trajectory.
    pub fn counters(&self) -> Stats {
        Stats {
            assembly_ns: 0,
            linear_ns: 0,
            factorisation_ns: 0,
            ..*self
        }
    }

    /// The counters of two stages together (e.g. settling and avalanche).
    pub fn plus(&self, o: &Stats) -> Stats {
        Stats {
            steps: self.steps + o.steps,
            rejected_error: self.rejected_error + o.rejected_error,
            rejected_newton: self.rejected_newton + o.rejected_newton,
            newton_iterations: self.newton_iterations + o.newton_iterations,
            jacobians: self.jacobians + o.jacobians,
            residuals: self.residuals + o.residuals,
            window_residuals: self.window_residuals + o.window_residuals,
            partial_jacobians: self.partial_jacobians + o.partial_jacobians,
            unfrozen: self.unfrozen + o.unfrozen,
            rescues: self.rescues + o.rescues,
            factorisations: self.factorisations + o.factorisations,
            krylov_iterations: self.krylov_iterations + o.krylov_iterations,
            krylov_fallbacks: self.krylov_fallbacks + o.krylov_fallbacks,
            refilled_cells: self.refilled_cells + o.refilled_cells,
            assembly_ns: self.assembly_ns + o.assembly_ns,
            linear_ns: self.linear_ns + o.linear_ns,
            factorisation_ns: self.factorisation_ns + o.factorisation_ns,
        }
    }
}

/// Where some legs of a run spent their wall time \[s\]: the seconds of
/// [`Stats`]'s `assembly_ns`, `linear_ns` and `factorisation_ns`, kept
/// across legs (a checkpoint's run state holds the earlier legs').
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorkSeconds {
    pub assembly: f64,
    pub linear: f64,
    pub factorisation: f64,
}

impl WorkSeconds {
    /// These seconds and those a stepper counted since its leg began.
    pub fn plus(&self, s: &Stats) -> WorkSeconds {
        WorkSeconds {
            assembly: self.assembly + s.assembly_ns as f64 * 1e-9,
            linear: self.linear + s.linear_ns as f64 * 1e-9,
            factorisation: self.factorisation + s.factorisation_ns as f64 * 1e-9,
        }
    }
}

/// Why a step could not be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    #[error("time step fell below {dt_min:e} s at t = {t} s (last failure: {reason})")]
    StepCollapse { t: f64, dt_min: f64, reason: String },
    #[error("non-finite {field} in cell {cell} at y = {y:.4e} m, t = {t} s")]
    NonFinite {
        field: &'static str,
        cell: CellName,
        y: f64,
        t: f64,
    },
    #[error("{field} = {value:e} outside [0, phi_rcp) in cell {cell} at y = {y:.4e} m, t = {t} s")]
    OutOfRange {
        field: &'static str,
        cell: CellName,
        y: f64,
        value: f64,
        t: f64,
    },
    #[error("linear solver failed at t = {t} s: {source}")]
    Linear { t: f64, source: LinearError },
    /// The interrupt flag ([`Stepper::set_interrupt`]) was raised during
    /// the step: the stepper is as it was before it, at `t`.
    #[error("interrupted at t = {t} s")]
    Interrupted { t: f64 },
}

enum Attempt {
    Accepted { error: f64 },
    Rejected { error: f64 },
    NewtonFailed(String),
}

/// Everything that determines the continuation of a stage: restoring it
/// into a stepper of the same discretisation continues bit-identically.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepperState {
    pub t: f64,
    pub x: Vec<f64>,
    pub prev: Vec<f64>,
    pub prev2: Vec<f64>,
    pub h_prev: f64,
    pub h_prev2: f64,
    pub history: usize,
    pub dt: f64,
    pub rescue_level: i32,
    pub rescue_age: usize,
    pub stats: Stats,
    /// Accepted steps since the stage began.
    #[serde(default)]
    pub stage_steps: usize,
    /// The sparse solver's spell on kept factors after failed sweeps (solves
    /// left, the next one's length): a resumed box solves its next systems
    /// as the uninterrupted run does.
    #[serde(default)]
    pub linear_spell: (usize, usize),
    /// The sparse solver's pattern and kept factors (none on the column).
    #[serde(default)]
    pub linear: Option<SparseState>,
}

/// The volume of the cell that holds vector index `k`.
fn slot_volume(l: &Layout, grid: &Grid, k: usize) -> f64 {
    let (c, j, _) = l.locate(k);
    let (i, j, kz) = l.cell(c, j);
    grid.volume_at(i, j, kz)
}

/// Integrates one stage of the model in time.
pub struct Stepper {
    pub disc: Discretisation,
    /// Raised to abandon the step under way ([`Stepper::set_interrupt`]).
    interrupt: Option<Arc<AtomicBool>>,
    pub opts: Numerics,
    /// Developer diagnostics (stderr).
    pub trace: Trace,
    ws: Workspace,
    solver: LinearSolver,
    /// Time of `x`.
    pub t: f64,
    /// Current state x_n.
    pub x: Vec<f64>,
    prev: Vec<f64>,
    prev2: Vec<f64>,
    h_prev: f64,
    h_prev2: f64,
    /// Number of valid states in (x, prev, prev2).
    history: usize,
    /// Accepted steps since the stage began: the stage's first state
    /// predicts the second and third steps, and its pore pressure, an
    /// algebraic unknown, is that of the previous stage's constraint.
    stage_steps: usize,
    /// Proposed next step.
    pub dt: f64,
    bdf: Bdf,
    trial: Vec<f64>,
    cand: Vec<f64>,
    pred: Vec<f64>,
    r_cand: Vec<f64>,
    /// The residual of the full Newton step, kept while the line search
    /// models the rows outside its window from it.
    r_full: Vec<f64>,
    row_scale: Vec<f64>,
    r: Vec<f64>,
    /// Scratch residual for the rows whose factors are kept.
    r_part: Vec<f64>,
    delta: Vec<f64>,
    /// The φ slots and their cells' volumes where the linear solve is
    /// iterative (empty otherwise), for [`Stepper::conserve_grains`].
    grain_slots: Vec<(usize, f64)>,
    /// Scratch of [`Stepper::conserve_grains`].
    grain_work: (Vec<f64>, Vec<f64>),
    weights: Vec<f64>,
    error_mask: Vec<bool>,
    /// Lagging level of the rescue mode (0 = off), see [`Stepper::step`].
    rescue_level: i32,
    /// Accepted steps since the rescue level last changed.
    rescue_age: usize,
    /// The discretisation's own lagging threshold.
    base_ghost: f64,
    pub stats: Stats,
}

impl Stepper {
    pub fn new(disc: Discretisation, opts: Numerics, t: f64, x: Vec<f64>) -> Stepper {
        let n = disc.len();
        assert_eq!(x.len(), n);
        let krylov = Method::Krylov {
            tolerance: opts.krylov_tolerance,
            max_iterations: opts.krylov_max_iter,
        };
        // The banded solver and the column preconditioner have the blocks
        // of a flat z; a 3-D grid of one periodic x-cell is no column.
        let column = disc.grid.is_column() && disc.layout.nv == NV;
        let solver = match (opts.linear, column) {
            (Linear::Auto, true) => {
                LinearSolver::Column(Box::new(BlockBanded::new(disc.grid.ny())))
            }
            (Linear::Direct, _) => LinearSolver::Sparse(Box::new(SparseLu::new(n, Method::Direct))),
            (Linear::Auto | Linear::Columns, _) if disc.layout.nv != NV => {
                LinearSolver::Sparse(Box::new(SparseLu::new(n, krylov)))
            }
            (Linear::Krylov, _) => LinearSolver::Sparse(Box::new(SparseLu::new(n, krylov))),
            (Linear::Auto | Linear::Columns, _) => LinearSolver::Sparse(Box::new(SparseLu::new(
                n,
                Method::Columns {
                    nx: disc.grid.nx(),
                    ny: disc.grid.ny(),
                    tolerance: opts.krylov_tolerance,
                    max_iterations: opts.krylov_max_iter,
                },
            ))),
        };
        let layout = disc.layout;
        let error_mask = (0..n)
            .map(|k| {
                let (i, j, var) = layout.locate(k);
                !layout.is_dummy(i, j, var)
            })
            .collect();
        let grain_slots: Vec<(usize, f64)> = if solver.iterative() {
            (PHI..n)
                .step_by(layout.nv)
                .map(|k| (k, slot_volume(&layout, &disc.grid, k)))
                .collect()
        } else {
            Vec::new()
        };
        let grain_work = if grain_slots.is_empty() {
            (Vec::new(), Vec::new())
        } else {
            (vec![0.0; n], vec![0.0; n])
        };
        let dt = opts.dt_initial;
        Stepper {
            interrupt: None,
            ws: Workspace::new(&disc.grid),
            solver,
            t,
            prev: x.clone(),
            prev2: x.clone(),
            trial: x.clone(),
            cand: x.clone(),
            pred: x.clone(),
            r_cand: vec![0.0; n],
            r_full: vec![0.0; n],
            row_scale: vec![1.0; n],
            x,
            h_prev: 0.0,
            h_prev2: 0.0,
            history: 1,
            stage_steps: 0,
            dt,
            bdf: Bdf {
                c0: 0.0,
                hist: vec![0.0; n],
            },
            r: vec![0.0; n],
            r_part: vec![0.0; n],
            delta: vec![0.0; n],
            grain_slots,
            grain_work,
            weights: vec![0.0; n],
            error_mask,
            rescue_level: 0,
            rescue_age: 0,
            base_ghost: disc.ghost_pressure,
            stats: Stats::default(),
            disc,
            opts,
            trace: Trace::default(),
        }
    }

    /// Replaces the discretisation (e.g. at the tilt) keeping the state, and
    /// restarts the multistep history with a first-order step of `dt`.
    pub fn restart(&mut self, disc: Discretisation, dt: f64) {
        assert_eq!(disc.len(), self.x.len());
        self.base_ghost = disc.ghost_pressure;
        self.disc = disc;
        self.set_rescue(0);
        self.history = 1;
        self.stage_steps = 0;
        self.dt = dt;
    }

    /// Error weights w_k = tol (scale_k + |x_k|), with φ absolute only.
    /// Solid velocities are weighted by the local solid content (a velocity
    /// of a phase that is absent carries no information); bed-normal
    /// velocities are no stricter than the 1 Pa·tol pore pressure they imply
    /// through drag. φ_pl is weighted by
    /// its effect on the contact pressure, tol (1 Pa + P) / |∂p_c/∂φ_pl|, at
    /// least tol · scale: at contact onset (φ ≈ φ_pl, where p_c ∝ (φ-φ_pl)³
    /// makes the equations nearly degenerate) and without contact it is free.
    fn update_weights(&mut self) {
        if self.disc.layout.nv == NV {
            self.update_weights_of::<NV>();
        } else {
            self.update_weights_of::<NV_3D>();
        }
    }

    /// [`Stepper::update_weights`] for blocks of `B` unknowns.
    fn update_weights_of<const B: usize>(&mut self) {
        let l = self.disc.layout;
        let tol = self.opts.tolerance;
        let closures = &self.disc.closures;
        // Block by block (one cell and its faces): the same weights as slot
        // by slot, without locating every slot.
        for j in 0..l.ny {
            for i in 0..l.columns() {
                let b = l.idx(i, j, 0);
                let phi_above = |v: &[f64]| {
                    if j + 1 < l.ny {
                        v[l.idx(i, j + 1, PHI)]
                    } else {
                        0.0
                    }
                };
                for var in 0..B {
                    let k = b + var;
                    let mag = self.x[k].abs().max(self.trial[k].abs());
                    let mut w = match var {
                        PHI | PHI_PL => tol * self.opts.phi_scale,
                        P | P_SS => tol * (self.opts.pressure_scale + mag),
                        US | UF | WS | WF => tol * (self.opts.velocity_scale + mag),
                        _ => tol * (self.opts.normal_velocity_scale + mag),
                    };
                    if var == PHI_PL {
                        // An error in φ_pl matters through the contact
                        // pressure: allow what changes P by tol (1 Pa + P).
                        let phi = self.trial[b + PHI];
                        let pc = closures.contact_pressure(phi, self.trial[k]);
                        let p = pc.value + self.trial[b + P_SS].max(0.0);
                        let sensitivity = pc.d_phi_pl.abs();
                        w = if sensitivity > 0.0 {
                            w.max(tol * (self.opts.pressure_scale + p) / sensitivity)
                        } else {
                            f64::INFINITY
                        };
                    }
                    if var == VS || var == VF {
                        // A normal velocity error matters through the pore
                        // pressure it implies by drag, δp ≈ β δv h (mass is
                        // guarded by φ).
                        let phi_c = 0.5 * (self.trial[b + PHI] + phi_above(&self.trial));
                        let beta = closures.drag(phi_c, 0.0).value + self.disc.beta_floor;
                        let h = self.disc.grid.y.centre_distance(j + 1);
                        w = w.max(tol * self.opts.pressure_scale / (beta * h));
                    }
                    if var == US || var == VS || var == WS {
                        let phi = if var != VS {
                            self.x[b + PHI]
                        } else {
                            0.5 * (self.x[b + PHI] + phi_above(&self.x))
                        };
                        w /= (phi / 0.5).clamp(1e-12, 1.0).powi(2);
                    }
                    self.weights[k] = w;
                }
            }
        }
    }

    fn wrms(&self, v: &[f64]) -> f64 {
        let mut s = 0.0;
        let mut n = 0usize;
        for k in 0..v.len() {
            if self.error_mask[k] {
                let e = v[k] / self.weights[k];
                s += e * e;
                n += 1;
            }
        }
        (s / n.max(1) as f64).sqrt()
    }

    fn set_bdf(&mut self, h: f64) {
        let n = self.x.len();
        if self.history >= 2 {
            let w = h / self.h_prev;
            self.bdf.c0 = (1.0 + 2.0 * w) / ((1.0 + w) * h);
            let a1 = -(1.0 + w) / h;
            let a2 = w * w / ((1.0 + w) * h);
            for k in 0..n {
                self.bdf.hist[k] = a1 * self.x[k] + a2 * self.prev[k];
            }
        } else {
            self.bdf.c0 = 1.0 / h;
            for k in 0..n {
                self.bdf.hist[k] = -self.x[k] / h;
            }
        }
    }

    /// Polynomial extrapolation of the last states to t + h.
    fn predict(&mut self, h: f64) {
        let n = self.x.len();
        match self.history {
            1 => self.pred.copy_from_slice(&self.x),
            2 => {
                let s = h / self.h_prev;
                for k in 0..n {
                    self.pred[k] = self.x[k] + s * (self.x[k] - self.prev[k]);
                }
            }
            _ => {
                // Lagrange through (t_n, t_{n-1}, t_{n-2}) evaluated at t_n + h.
                let (t0, t1, t2) = (0.0, -self.h_prev, -self.h_prev - self.h_prev2);
                let l0 = (h - t1) * (h - t2) / ((t0 - t1) * (t0 - t2));
                let l1 = (h - t0) * (h - t2) / ((t1 - t0) * (t1 - t2));
                let l2 = (h - t0) * (h - t1) / ((t2 - t0) * (t2 - t1));
                for k in 0..n {
                    self.pred[k] = l0 * self.x[k] + l1 * self.prev[k] + l2 * self.prev2[k];
                }
            }
        }
        // Pressure is algebraic; velocities too in practice: extrapolation
        // of them is still the best Newton guess.
    }

    /// Makes an iterative solve's update conserve the grain volume as an
    /// exact one does.
    ///
    /// The grain volume G = Σ V φ is linear in the state, and the φ rows
    /// weighted by their cells' volumes sum to c₀ (G − G_hist): the fluxes
    /// cancel between cells and vanish at walls. So Σ V (r + J δ)_φ is the
    /// grain-volume residual the update leaves, exactly; a direct solve
    /// makes it round-off, GMRES only to its tolerance. It is removed along
    /// d = |δφ| (the cells whose content the update moves): δ ← δ + α d
    /// with α = −Σ V (r + J δ)_φ / Σ V (J d)_φ, a change of the order of
    /// GMRES's own error in the other rows (docs/NUMERICS.md §12).
    fn conserve_grains(&mut self) {
        if self.grain_slots.is_empty() {
            return;
        }
        let (jv, d) = &mut self.grain_work;
        self.solver.multiply(&self.delta, jv);
        let left: f64 = self
            .grain_slots
            .iter()
            .map(|&(k, v)| v * (self.r[k] + jv[k]))
            .sum();
        d.fill(0.0);
        for &(k, _) in &self.grain_slots {
            d[k] = self.delta[k].abs();
        }
        self.solver.multiply(d, jv);
        let slope: f64 = self.grain_slots.iter().map(|&(k, v)| v * jv[k]).sum();
        let alpha = -left / slope;
        if slope != 0.0 && alpha.is_finite() {
            for &(k, _) in &self.grain_slots {
                self.delta[k] += alpha * d[k];
            }
        }
    }

    /// Newton iterations from the predictor; leaves the solution in `trial`.
    ///
    /// Each update is globalised by backtracking on the row-equilibrated
    /// residual norm (Armijo condition), so that the sign-like frictional
    /// stress at a bed surface cannot make the iterates cycle.
    fn newton(&mut self) -> Result<(), String> {
        self.trial.copy_from_slice(&self.pred);
        let phi_max = self.disc.closures.contact.phi_rcp;
        // The first assembly, at the predictor, also freezes the ghost
        // viscosities there for the whole attempt.
        self.solver.unfreeze();
        let clock = Instant::now();
        assemble_jacobian(
            &self.disc,
            &self.trial,
            &self.bdf,
            &mut self.ws,
            &mut self.r,
            &mut self.solver,
            Assembly::Predictor,
        );
        self.stats.assembly_ns += elapsed_ns(clock);
        self.stats.jacobians += 1;
        // Whether the last update was damped (or the search failed): then
        // the next full step is likely rejected too (79 % in the bench,
        // against 26 % after a full step), and its first trial assembles
        // the residual only.
        let mut last_damped = false;
        // The window of the last update, if it was damped.
        let mut last_window: Option<std::ops::Range<usize>> = None;
        for it in 0..self.opts.newton_max_iter {
            if self.interrupted() {
                return Err("interrupted".into());
            }
            self.stats.newton_iterations += 1;
            for (d, r) in self.delta.iter_mut().zip(&self.r) {
                *d = -r;
            }
            let clock = Instant::now();
            let solved = self.solver.solve(&mut self.delta);
            self.stats.linear_ns += elapsed_ns(clock);
            solved.map_err(|e| e.to_string())?;
            self.conserve_grains();
            if it == 0 && self.opts.reuse_clear_fluid {
                // The rows above the grains are linear in the attempt's
                // unknowns (clear fluid, lagged ghost viscosity): keep
                // their factors, assemble only their residual from now on.
                if let Some(from) = self.grain_free_rows() {
                    self.solver.freeze_rows_from(from);
                }
            }
            self.row_scale.copy_from_slice(self.solver.row_scale());
            // Keep φ below random close packing.
            let mut lambda = 1.0f64;
            for k in (PHI..self.x.len()).step_by(self.disc.layout.nv) {
                let next = self.trial[k] + self.delta[k];
                if next >= phi_max {
                    let room = 0.5 * (phi_max - self.trial[k]);
                    lambda = lambda.min(room / self.delta[k]);
                }
            }
            self.update_weights();
            // Where φ_pl is free (no contact: its error weight is infinite,
            // it changes nothing else) its equation leaves the merit. The
            // free φ_pl of the nearly empty cells above the bed takes large
            // Newton updates across the gate of its clip, and in the merit
            // they blocked the line search for the equations that matter
            // (measured: 20–25 % fewer Newton iterations, 30 % fewer
            // rejected steps on the figure-2 runs, two samples each).
            for k in (PHI_PL..self.x.len()).step_by(self.disc.layout.nv) {
                if self.weights[k].is_infinite() {
                    self.row_scale[k] = 0.0;
                }
            }
            let merit0 = merit(&self.r, &self.row_scale);
            let size = self.wrms(&self.delta);
            if !size.is_finite() {
                return Err("non-finite Newton update".into());
            }
            self.debug_newton(it, size, lambda);
            if lambda == 1.0 && size <= self.opts.newton_fraction {
                for (x, d) in self.trial.iter_mut().zip(&self.delta) {
                    *x += d;
                }
                return Ok(());
            }
            // Backtracking on the Armijo condition. The model's kinks (δ clip,
            // ν_max cap, sources ∝ |D|) can defeat it for every λ; then the
            // best step tried is taken and the iteration limit decides.
            // The first (full) trial assembles the Jacobian too, as it is
            // usually accepted (unless the last update was damped); shorter
            // trials assemble residuals only (values only, no gradients:
            // ~2× cheaper). Either way the iterates are the same.
            //
            // Shorter trials assemble only a window of rows around where the
            // full step raised the merit (the bed surface, in practice) and
            // model the other rows along the line as r(λ) ≈ (1-λ) r(0) +
            // λ² r(1), which has Newton's slope at λ = 0 and is exact at both
            // ends. After a damped update the full step's first trial uses
            // the last update's window too, with r(λ) ≈ (1-λ) r(0) outside
            // (there is no r(1) yet). A trial accepted on that estimate is
            // assembled in full (it is needed anyway) and re-tested; if the
            // model was wrong there, the search goes on with full residuals.
            let mut best: Option<(f64, f64)> = None;
            let mut accepted = false;
            let mut jacobian_at_cand = false;
            let mut window: Option<std::ops::Range<usize>> = None;
            if let Some(rows) = last_window.take() {
                window = Some(rows);
                self.r_full.fill(0.0);
            }
            let mut hot = window.clone();
            for trial in 0..self.opts.line_search_halvings.max(1) {
                for k in 0..self.trial.len() {
                    self.cand[k] = self.trial[k] + lambda * self.delta[k];
                }
                jacobian_at_cand = trial == 0 && !last_damped;
                let m = if let Some(rows) = window.clone() {
                    let clock = Instant::now();
                    self.disc.assemble_rows(
                        &self.cand,
                        &self.bdf,
                        &mut self.ws,
                        &mut self.r_cand,
                        &mut NoJacobian,
                        rows.clone(),
                    );
                    self.stats.assembly_ns += elapsed_ns(clock);
                    self.stats.window_residuals += 1;
                    let estimate = self.windowed_merit(&rows, lambda);
                    if estimate.is_finite() && estimate <= (1.0 - 1e-4 * lambda) * merit0 {
                        // Confirm with the full residual (and Jacobian).
                        self.assemble_candidate(lambda);
                        jacobian_at_cand = true;
                        let m = merit(&self.r_cand, &self.row_scale);
                        if m <= (1.0 - 1e-4 * lambda) * merit0 {
                            accepted = true;
                            break;
                        }
                        window = None;
                        m
                    } else {
                        estimate
                    }
                } else {
                    if jacobian_at_cand {
                        self.assemble_candidate(lambda);
                    } else {
                        let clock = Instant::now();
                        self.disc.assemble_parallel(
                            &self.cand,
                            &self.bdf,
                            &mut self.ws,
                            &mut self.r_cand,
                            &mut NoJacobian,
                        );
                        self.stats.assembly_ns += elapsed_ns(clock);
                        self.stats.residuals += 1;
                    }
                    let m = merit(&self.r_cand, &self.row_scale);
                    if m.is_finite() && m <= (1.0 - 1e-4 * lambda) * merit0 {
                        accepted = true;
                        break;
                    }
                    if trial == 0 && m.is_finite() {
                        window = self.merit_window();
                        hot = window.clone();
                        if window.is_some() {
                            self.r_full.copy_from_slice(&self.r_cand);
                        }
                    }
                    m
                };
                if m.is_finite() && best.is_none_or(|(_, bm)| m < bm) {
                    best = Some((lambda, m));
                } else if best.is_some_and(|(_, bm)| bm < merit0) {
                    // Past a minimum along the direction that improves on
                    // the current iterate: shorter steps will not do better.
                    break;
                }
                lambda *= 0.5;
            }
            last_damped = !accepted || lambda < 1.0;
            last_window = if last_damped { hot } else { None };
            if accepted && !jacobian_at_cand {
                self.assemble_candidate(lambda);
            }
            if !accepted {
                let Some((l_best, _)) = best else {
                    return Err(format!("non-finite residual at Newton iteration {it}"));
                };
                for k in 0..self.trial.len() {
                    self.cand[k] = self.trial[k] + l_best * self.delta[k];
                }
                self.assemble_candidate(l_best);
            }
            std::mem::swap(&mut self.trial, &mut self.cand);
            std::mem::swap(&mut self.r, &mut self.r_cand);
        }
        let (field, cell, ratio) = self.worst_update(false);
        Err(format!(
            "Newton did not converge in {} iterations; largest update: {field} in cell {cell} \
             at {ratio:.2e} × its tolerance",
            self.opts.newton_max_iter
        ))
    }

    /// The rows of cells where the full Newton step raised the merit, if
    /// they are few: the smallest range holding every cell whose increase
    /// is at least 1 % of the largest, widened by two cells.
    fn merit_window(&self) -> Option<std::ops::Range<usize>> {
        let l = self.disc.layout;
        let per_row = l.columns() * l.nv;
        let rows = self.r.len() / per_row;
        let rise = |j: usize| -> f64 {
            (j * per_row..(j + 1) * per_row)
                .map(|k| {
                    let (a, b) = (
                        self.r_cand[k] * self.row_scale[k],
                        self.r[k] * self.row_scale[k],
                    );
                    a * a - b * b
                })
                .sum()
        };
        let rises: Vec<f64> = (0..rows).map(rise).collect();
        let top = rises.iter().cloned().fold(0.0, f64::max);
        if top <= 0.0 {
            return None;
        }
        let hot = |j: &usize| rises[*j] >= 0.01 * top;
        let first = (0..rows).find(hot)?;
        let last = (0..rows).rev().find(hot)?;
        let range = first.saturating_sub(2)..(last + 3).min(rows);
        (range.len() <= self.opts.window_max_rows.min(rows / 4)).then_some(range)
    }

    /// The merit at `cand` = trial + λ δ from the window rows of `r_cand`
    /// and, outside them, r(λ) ≈ (1-λ) r(0) + λ² r(1) (`r_full` = r(1), or
    /// zero when the full step has not been assembled).
    fn windowed_merit(&self, rows: &std::ops::Range<usize>, lambda: f64) -> f64 {
        let per_row = self.disc.layout.columns() * self.disc.layout.nv;
        let inside = rows.start * per_row..rows.end * per_row;
        let mut sum = 0.0;
        for k in 0..self.r.len() {
            let v = if inside.contains(&k) {
                self.r_cand[k]
            } else {
                (1.0 - lambda) * self.r[k] + lambda * lambda * self.r_full[k]
            };
            let a = v * self.row_scale[k];
            sum += a * a;
        }
        sum.sqrt()
    }

    /// The unknown with the largest weighted Newton update: (field, cell, ratio).
    /// With `masked`, only the unknowns of the error norm count.
    fn worst_update(&self, masked: bool) -> (&'static str, CellName, f64) {
        let (mut worst, mut at) = (0.0f64, 0usize);
        for k in 0..self.delta.len() {
            if masked && !self.error_mask[k] {
                continue;
            }
            let e = (self.delta[k] / self.weights[k]).abs();
            if e > worst || !e.is_finite() {
                worst = e;
                at = k;
                if !e.is_finite() {
                    break;
                }
            }
        }
        let (cell, var) = self.disc.layout.name(at);
        (super::layout::NAMES[var], cell, worst)
    }

    /// Residual and Jacobian at the candidate `cand` = `trial` + λ `delta`
    /// into `r_cand`, `solver`.
    fn assemble_candidate(&mut self, lambda: f64) {
        if let LinearSolver::Column(b) = &mut self.solver {
            // The grain-free rows must still be grain-free at the candidate
            // (an iterate can throw ghost grains up), the kept ones and the
            // active ones below them: the flux through the face between
            // them is in both, fresh below and kept above, and only while
            // φ ≈ 0 on both sides do the two agree and the update conserve
            // the grains to round-off. Else assemble every row again.
            if let Some(from) = b.frozen_from() {
                let l = self.disc.layout;
                let empty_from = from.saturating_sub(EMPTY_ROWS_ACTIVE);
                let empty = self.opts.empty_phi;
                let filled = (l.idx(0, empty_from, PHI)..self.cand.len())
                    .step_by(l.nv)
                    .any(|k| self.cand[k].abs() >= empty);
                if filled {
                    b.unfreeze();
                    self.stats.unfrozen += 1;
                } else {
                    self.stats.partial_jacobians += 1;
                }
            }
        }
        let clock = Instant::now();
        assemble_jacobian(
            &self.disc,
            &self.cand,
            &self.bdf,
            &mut self.ws,
            &mut self.r_cand,
            &mut self.solver,
            Assembly::Candidate {
                r_trial: &self.r,
                lambda,
                scratch: &mut self.r_part,
            },
        );
        self.stats.assembly_ns += elapsed_ns(clock);
        self.stats.jacobians += 1;
    }

    /// The first row of cells whose factors can be kept: [`EMPTY_ROWS_ACTIVE`]
    /// rows above the highest row with grains (|φ| ≥ `solver.empty_phi` at the
    /// attempt's start or predictor); `None` if that is past the top.
    fn grain_free_rows(&self) -> Option<usize> {
        let l = self.disc.layout;
        let has_grains = |j: usize| {
            (0..l.columns()).any(|i| {
                let k = l.idx(i, j, PHI);
                self.x[k].abs() >= self.opts.empty_phi || self.pred[k].abs() >= self.opts.empty_phi
            })
        };
        let top = (0..l.ny).rev().find(|&j| has_grains(j));
        let from = top.map_or(0, |j| j + 1) + EMPTY_ROWS_ACTIVE;
        (from < l.ny).then_some(from)
    }

    /// Prints Newton progress when tracing Newton and t ≥ its start time.
    fn debug_newton(&self, it: usize, size: f64, lambda: f64) {
        let Some(t0) = self.trace.newton_from else {
            return;
        };
        if self.t < t0 {
            return;
        }
        let l = self.disc.layout;
        let (mut worst, mut at) = (0.0f64, 0usize);
        for k in 0..self.delta.len() {
            let e = (self.delta[k] / self.weights[k]).abs();
            if e > worst {
                worst = e;
                at = k;
            }
        }
        let (c, j, var) = l.locate(at);
        let (cell, _) = l.name(at);
        if self.trace.cells {
            for jj in j.saturating_sub(2)..(j + 3).min(l.ny) {
                let b = l.idx(c, jj, 0);
                let s: Vec<String> = (0..l.nv)
                    .map(|v| {
                        format!(
                            "{}={:.4e}({:+.1e})",
                            super::layout::NAMES[v],
                            self.trial[b + v],
                            self.delta[b + v]
                        )
                    })
                    .collect();
                eprintln!("     j{jj} {}", s.join(" "));
            }
        }
        eprintln!(
            "  newton it {it} |d|={size:.3e} lambda={lambda} worst {} {cell} d={:.3e} x={:.3e} merit={:.3e}",
            super::layout::NAMES[var],
            self.delta[at],
            self.trial[at],
            merit(&self.r, &self.row_scale)
        );
    }

    /// The SedFoam clips after a step: φ_pl in its range, p_ss ≥ 0.
    fn clip(&mut self) {
        let dil = self.disc.closures.dilatancy;
        let n = self.trial.len();
        for k in (0..n).step_by(self.disc.layout.nv) {
            if self.disc.dilatancy {
                self.trial[k + PHI_PL] = dil.clip_phi_pl(self.trial[k + PHI_PL]);
            }
            self.trial[k + P_SS] = self.trial[k + P_SS].max(0.0);
        }
    }

    fn attempt(&mut self, h: f64) -> Attempt {
        self.set_bdf(h);
        self.predict(h);
        if let Err(e) = self.newton() {
            return Attempt::NewtonFailed(e);
        }
        // A negative φ beyond round-off (the ghost suspension emptied by a
        // too-long step) is a failed attempt: retry shorter. An undershoot
        // that the stage inherited may persist, not deepen.
        let l = self.disc.layout;
        let floor = self.opts.phi_floor();
        if let Some(k) = (PHI..self.trial.len())
            .step_by(l.nv)
            .find(|&k| self.trial[k] < floor && self.trial[k] < self.x[k])
        {
            let (cell, _) = l.name(k);
            return Attempt::NewtonFailed(format!(
                "phi = {:e} < 0 in cell {cell} at y = {:.4e} m",
                self.trial[k],
                self.disc.grid.y.centre(cell.j)
            ));
        }
        self.clip();
        if self.history == 1 {
            return Attempt::Accepted { error: 0.0 };
        }
        let factor = if self.history >= 3 {
            let w = h / self.h_prev;
            let a = h * (1.0 + w) / (1.0 + 2.0 * w);
            let big_h = h + self.h_prev + self.h_prev2;
            a / (a + big_h)
        } else {
            h / (2.0 * h + self.h_prev)
        };
        for k in 0..self.x.len() {
            self.delta[k] = factor * (self.trial[k] - self.pred[k]);
        }
        // The pore pressure is the multiplier of the volume constraint: it
        // jumps where the constraint changes (the tilt, the start of a
        // stage), so the stage's first state does not predict it. The two
        // steps whose predictor uses that state leave it out of the error,
        // and every step with `solver.pressure_error` off (a box's cases).
        if self.stage_steps < 3 || !self.opts.pressure_error {
            for k in (P..self.x.len()).step_by(self.disc.layout.nv) {
                self.delta[k] = 0.0;
            }
        }
        self.update_weights();
        let error = self.wrms(&self.delta);
        if self.trace.error {
            let (field, cell, ratio) = self.worst_update(true);
            eprintln!(
                "t {:.4} h {h:.3e} err {error:.3e} worst {field} {cell} ratio {ratio:.3e}",
                self.t
            );
        }
        if error <= 1.0 {
            Attempt::Accepted { error }
        } else {
            Attempt::Rejected { error }
        }
    }

    /// Takes one accepted step of at most `h_limit`; returns the step taken.
    ///
    /// Rescue mode: where the particle pressure is small (a partly filled
    /// surface cell, contact onset), τ = μ P sign(D) is a regularised step
    /// function of the strain rate and Newton can fail at every step size.
    /// After `solver.rescue_after_failures` consecutive failures the
    /// threshold below which ν^s is lagged (explicit, from the predictor)
    /// rises by `solver.rescue_factor`; it drops back one level after
    /// `solver.rescue_hold_steps` accepted steps. The lag is a first-order
    /// splitting of a stress bounded by μ P ≤ 10 Pa in the few cells
    /// concerned; the local error estimate still controls the step.
    ///
    /// An interrupt raised during the step abandons it at the next Newton
    /// iteration, restores the counters, the rescue level, the linear
    /// solver's spell and the sparse pattern and kept factors it
    /// changed, and returns
    /// [`StepError::Interrupted`]: the stepper is as before the step, so a
    /// checkpoint of it continues as the uninterrupted run.
    pub fn step(&mut self, h_limit: f64) -> Result<f64, StepError> {
        let before = self.solver.sparse_stats().unwrap_or_default();
        let kept = (self.stats, self.rescue_level, self.rescue_age);
        let t0 = self.t;
        let spell = self.solver.spell();
        self.solver.begin_step();
        let taken = self.step_inner(h_limit);
        if let Err(StepError::Interrupted { .. }) = taken {
            let (stats, level, age) = kept;
            self.stats = stats;
            self.set_rescue(level);
            self.rescue_age = age;
            self.solver.set_spell(spell);
            self.solver.abandon_step();
            return taken;
        }
        self.solver.end_step();
        if let Some(after) = self.solver.sparse_stats() {
            let factorisations = after.factorisations - before.factorisations;
            let krylov = after.krylov_iterations - before.krylov_iterations;
            let fallbacks = after.krylov_fallbacks - before.krylov_fallbacks;
            self.stats.factorisations += factorisations;
            self.stats.krylov_iterations += krylov;
            self.stats.krylov_fallbacks += fallbacks;
            self.stats.factorisation_ns += after.factorisation_ns - before.factorisation_ns;
            if self.trace.linear {
                eprintln!(
                    "t {t0:.4} {} newton {} krylov {krylov} fallbacks {fallbacks} factorisations {factorisations}",
                    if taken.is_ok() { "step" } else { "failed" },
                    self.stats.newton_iterations - kept.0.newton_iterations,
                );
            }
        }
        taken
    }

    /// The flag that abandons a step under way when raised (checked at
    /// every Newton iteration).
    pub fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        self.interrupt = Some(flag);
    }

    fn interrupted(&self) -> bool {
        self.interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Relaxed))
    }

    fn step_inner(&mut self, h_limit: f64) -> Result<f64, StepError> {
        let mut h = self.dt.min(h_limit).min(self.opts.dt_max);
        let mut failures = 0;
        let mut rejections = 0;
        let mut last_reason = String::from("the first attempt was already below dt_min");
        loop {
            if h < self.opts.dt_min {
                return Err(StepError::StepCollapse {
                    t: self.t,
                    dt_min: self.opts.dt_min,
                    reason: last_reason,
                });
            }
            let outcome = self.attempt(h);
            if self.interrupted() {
                return Err(StepError::Interrupted { t: self.t });
            }
            match outcome {
                Attempt::Accepted { error } => {
                    self.accept(h)?;
                    let growth = if error > 0.0 {
                        (0.9 * error.powf(-1.0 / 3.0)).clamp(0.2, self.opts.max_ratio)
                    } else {
                        self.opts.max_ratio
                    };
                    self.dt = (h * growth).min(self.opts.dt_max);
                    if self.rescue_level > 0 {
                        self.rescue_age += 1;
                        if self.rescue_age >= self.opts.rescue_hold_steps {
                            self.set_rescue(self.rescue_level - 1);
                        }
                    }
                    return Ok(h);
                }
                Attempt::Rejected { error } => {
                    self.stats.rejected_error += 1;
                    let (field, cell, ratio) = self.worst_update(true);
                    last_reason = format!(
                        "local error {error:.2e} × tolerance; largest: {field} in cell {cell} \
                         at {ratio:.2e} × its weight"
                    );
                    h *= (0.9 * error.powf(-1.0 / 3.0)).clamp(0.1, 0.9);
                    // An error that does not shrink with the step is a
                    // switch flipping inside it: lag as after Newton failures.
                    rejections += 1;
                    let every = self.opts.rescue_after_rejections;
                    if rejections % every == 0 && self.rescue_level < self.opts.rescue_max_level {
                        self.set_rescue(self.rescue_level + 1);
                        self.stats.rescues += 1;
                    }
                }
                Attempt::NewtonFailed(reason) => {
                    if self.trace.fail {
                        eprintln!("REJECT t={:.4} h={h:.3e}: {reason}", self.t);
                    }
                    self.stats.rejected_newton += 1;
                    failures += 1;
                    let every = self.opts.rescue_after_failures;
                    if failures % every == 0 && self.rescue_level < self.opts.rescue_max_level {
                        self.set_rescue(self.rescue_level + 1);
                        self.stats.rescues += 1;
                        // Retry the first step size that failed, with the lag in place.
                        h /= self.opts.newton_failure_factor.powi(every as i32 - 1);
                        continue;
                    }
                    h *= self.opts.newton_failure_factor;
                    if h < self.opts.dt_min {
                        return Err(StepError::StepCollapse {
                            t: self.t,
                            dt_min: self.opts.dt_min,
                            reason,
                        });
                    }
                }
            }
        }
    }

    /// Takes the attempt's solution as the step of size `h`.
    fn accept(&mut self, h: f64) -> Result<(), StepError> {
        self.check_finite()?;
        std::mem::swap(&mut self.prev2, &mut self.prev);
        std::mem::swap(&mut self.prev, &mut self.x);
        self.x.copy_from_slice(&self.trial);
        self.refill_deficits();
        self.h_prev2 = self.h_prev;
        self.h_prev = h;
        self.t += h;
        self.history = (self.history + 1).min(3);
        self.stage_steps += 1;
        self.stats.steps += 1;
        Ok(())
    }

    /// Cells whose content has drifted below half the accepted undershoot
    /// are emptied, in the accepted state and in the two states of the BDF
    /// history (so the next steps see a cell at rest), and in each state
    /// what that changes is taken from, or given to, the cells with grains
    /// in proportion to their content: every state keeps its grain volume
    /// to round-off, which the BDF formulas' own conservation needs.
    /// Round-off negative content of clear fluid, carried by the ghost
    /// velocities like grains, otherwise gathers where they converge
    /// (docs/NUMERICS.md §6 item 5).
    fn refill_deficits(&mut self) {
        let nv = self.disc.layout.nv;
        let threshold = 0.5 * self.opts.phi_floor();
        let emptied: Vec<usize> = (PHI..self.x.len())
            .step_by(nv)
            .filter(|&k| self.x[k] < threshold)
            .collect();
        if emptied.is_empty() {
            return;
        }
        let volume = |k: usize| slot_volume(&self.disc.layout, &self.disc.grid, k);
        let balance = |state: &[f64]| -> (f64, f64) {
            let removed: f64 = emptied.iter().map(|&k| state[k] * volume(k)).sum();
            let content: f64 = (PHI..state.len())
                .step_by(nv)
                .filter(|&k| state[k] > 0.0 && !emptied.contains(&k))
                .map(|k| state[k] * volume(k))
                .sum();
            (removed, content)
        };
        // Grains enough to take the deficit from in every state (a box of
        // nothing but fluid has none): otherwise the state stays as it is.
        let balances = [balance(&self.x), balance(&self.prev), balance(&self.prev2)];
        if balances
            .iter()
            .any(|&(removed, content)| content <= 0.0 || removed + content <= 0.0)
        {
            return;
        }
        let states = [&mut self.x, &mut self.prev, &mut self.prev2];
        for (state, (removed, content)) in states.into_iter().zip(balances) {
            for &k in &emptied {
                state[k] = 0.0;
            }
            let keep = 1.0 + removed / content;
            for k in (PHI..state.len()).step_by(nv) {
                if state[k] > 0.0 {
                    state[k] *= keep;
                }
            }
        }
        self.stats.refilled_cells += emptied.len();
    }

    /// The state at time `t` in the last accepted step, [t_n - h, t_n], by
    /// the integrator's own interpolant: the quadratic through the last
    /// three states (the BDF2 polynomial), or the line through the last
    /// two after the first step of a stage. Exact at the step ends.
    pub fn interpolate(&self, t: f64, out: &mut [f64]) {
        let h1 = self.h_prev;
        debug_assert!(
            self.history == 1 || (t <= self.t && t >= self.t - h1 * (1.0 + 1e-9)),
            "t = {t} outside the last step [{}, {}]",
            self.t - h1,
            self.t
        );
        let s = t - self.t;
        match self.history {
            1 => out.copy_from_slice(&self.x),
            2 => {
                let w = -s / h1;
                for k in 0..out.len() {
                    out[k] = (1.0 - w) * self.x[k] + w * self.prev[k];
                }
            }
            _ => {
                let (t1, t2) = (-h1, -h1 - self.h_prev2);
                let l0 = (s - t1) * (s - t2) / (t1 * t2);
                let l1 = s * (s - t2) / (t1 * (t1 - t2));
                let l2 = s * (s - t1) / (t2 * (t2 - t1));
                for k in 0..out.len() {
                    out[k] = l0 * self.x[k] + l1 * self.prev[k] + l2 * self.prev2[k];
                }
            }
        }
    }

    /// Work counters of the sparse linear solver (`None` on the column path).
    pub fn sparse_stats(&self) -> Option<crate::linalg::SparseStats> {
        self.solver.sparse_stats()
    }

    /// Size of the last accepted step \[s\] (0 before the first).
    pub fn last_step(&self) -> f64 {
        if self.history >= 2 { self.h_prev } else { 0.0 }
    }

    /// The state to checkpoint.
    pub fn state(&self) -> StepperState {
        StepperState {
            t: self.t,
            x: self.x.clone(),
            prev: self.prev.clone(),
            prev2: self.prev2.clone(),
            h_prev: self.h_prev,
            h_prev2: self.h_prev2,
            history: self.history,
            dt: self.dt,
            rescue_level: self.rescue_level,
            rescue_age: self.rescue_age,
            stats: self.stats,
            stage_steps: self.stage_steps,
            linear_spell: self.solver.spell(),
            linear: self.solver.sparse_state(),
        }
    }

    /// Continues from a checkpointed state (same discretisation).
    pub fn restore(&mut self, s: StepperState) -> Result<(), String> {
        let n = self.x.len();
        if s.x.len() != n || s.prev.len() != n || s.prev2.len() != n {
            return Err(format!(
                "the checkpoint holds {} unknowns, this case has {n}",
                s.x.len()
            ));
        }
        self.t = s.t;
        self.x = s.x;
        self.prev = s.prev;
        self.prev2 = s.prev2;
        self.h_prev = s.h_prev;
        self.h_prev2 = s.h_prev2;
        self.history = s.history;
        self.stage_steps = s.stage_steps;
        self.dt = s.dt;
        self.stats = s.stats;
        self.set_rescue(s.rescue_level);
        self.rescue_age = s.rescue_age;
        self.solver.set_spell(s.linear_spell);
        if let Some(linear) = s.linear {
            self.solver
                .restore_sparse(linear)
                .map_err(|e| format!("the checkpoint's linear solver: {e}"))?;
        }
        Ok(())
    }

    fn set_rescue(&mut self, level: i32) {
        self.rescue_level = level;
        self.rescue_age = 0;
        self.disc.ghost_pressure = self.base_ghost * self.opts.rescue_factor.powi(level);
    }

    fn check_finite(&self) -> Result<(), StepError> {
        let l = self.disc.layout;
        let phi_rcp = self.disc.closures.contact.phi_rcp;
        // The cell is named only for the message: this runs on every attempt.
        let at = |k: usize| {
            let (cell, var) = l.name(k);
            (cell, var, self.disc.grid.y.centre(cell.j))
        };
        for (k, &v) in self.trial.iter().enumerate() {
            if !v.is_finite() {
                let (cell, var, y) = at(k);
                return Err(StepError::NonFinite {
                    field: super::layout::NAMES[var],
                    cell,
                    y,
                    t: self.t,
                });
            }
            // φ may undershoot zero by round-off of the flux balance (as
            // in `attempt`, an inherited undershoot may persist).
            if k % l.nv == PHI {
                let low = v < self.opts.phi_floor() && v < self.x[k];
                if low || v >= phi_rcp {
                    let (cell, _, y) = at(k);
                    return Err(StepError::OutOfRange {
                        field: "phi",
                        cell,
                        y,
                        value: v,
                        t: self.t,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Which assembly [`assemble_jacobian`] does.
enum Assembly<'a> {
    /// At the step's predictor, the reference state: the ghost viscosities
    /// are frozen there in the same pass
    /// ([`Workspace::freeze_next`]).
    Predictor,
    /// At a Newton candidate `trial` + λ δ, where `r_trial` is the residual
    /// at `trial`; `scratch` holds the kept rows' residual where it must be
    /// assembled.
    Candidate {
        r_trial: &'a [f64],
        lambda: f64,
        scratch: &'a mut [f64],
    },
}

/// Clears `solver` and assembles the residual at `x` into `r` and the
/// Jacobian into `solver`, dispatching on the solver once (not per entry).
/// Where the column solver keeps the factors of the grain-free top rows,
/// only the rows below them are assembled with their Jacobian. Where the kept rows are linear in the attempt's unknowns
/// ([`Closures::clear_fluid_is_linear`]) δ solved them exactly, so their
/// residual at trial + λ δ is (1 - λ) times that at trial
/// (docs/NUMERICS.md §4; measured on the bench: within 2.3e-11 of the
/// assembled one in the row-equilibrated merit); else it is assembled,
/// values only.
///
/// [`Closures::clear_fluid_is_linear`]: crate::closures::Closures::clear_fluid_is_linear
fn assemble_jacobian(
    disc: &Discretisation,
    x: &[f64],
    bdf: &Bdf,
    ws: &mut Workspace,
    r: &mut [f64],
    solver: &mut LinearSolver,
    what: Assembly,
) {
    solver.clear();
    let freeze = match what {
        Assembly::Predictor => true,
        Assembly::Candidate {
            r_trial,
            lambda,
            scratch,
        } => {
            if let LinearSolver::Column(b) = &mut *solver
                && let Some(from) = b.frozen_from()
            {
                disc.assemble_rows(x, bdf, ws, r, b.as_mut(), 0..from);
                let k = disc.layout.idx(0, from, 0);
                if disc.closures.clear_fluid_is_linear() {
                    for (rk, old) in r[k..].iter_mut().zip(&r_trial[k..]) {
                        *rk = (1.0 - lambda) * old;
                    }
                } else {
                    let ny = disc.grid.ny();
                    disc.assemble_rows(x, bdf, ws, scratch, &mut NoJacobian, from..ny);
                    r[k..].copy_from_slice(&scratch[k..]);
                }
                return;
            }
            false
        }
    };
    if freeze {
        ws.freeze_next();
    }
    match solver {
        LinearSolver::Column(b) => disc.assemble(x, bdf, ws, r, b.as_mut()),
        LinearSolver::Sparse(s) => disc.assemble_parallel(x, bdf, ws, r, s.as_mut()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closures::Closures;
    use crate::mesh::Grid;

    /// The trace items parse in any order; a bad time or an unknown item
    /// is refused with the item named and the valid list.
    #[test]
    fn the_trace_items_parse_and_bad_ones_are_named() {
        let t = Trace::parse("linear, newton=47.5,cells").expect("valid items");
        assert_eq!(
            t,
            Trace {
                newton_from: Some(47.5),
                cells: true,
                linear: true,
                ..Trace::default()
            }
        );
        assert_eq!(Trace::parse("").expect("nothing"), Trace::default());
        let e = Trace::parse("newton=soon").expect_err("not a time");
        assert!(e.contains("newton=soon"), "{e}");
        let e = Trace::parse("error,krylov").expect_err("unknown");
        assert!(e.contains("`krylov`") && e.contains("linear"), "{e}");
    }

    /// Cells drifted below half the accepted undershoot are emptied in the
    /// state and its history; the grain volume stays what it was; shallower
    /// round-off undershoots and every other unknown are left alone.
    #[test]
    fn a_drifted_deficit_is_emptied_and_taken_from_the_grains() {
        let grid = Grid::column(12, 0.01, 5.0, 3e-4);
        let opts = Numerics::default();
        let disc = Discretisation::new(grid, Closures::montella2021(), [0.0, -9.81], true, &opts);
        let l = disc.layout;
        let mut x = vec![0.0; l.len()];
        for j in 0..12 {
            x[l.idx(0, j, PHI)] = if j < 6 { 0.58 - 0.01 * j as f64 } else { 0.0 };
            x[l.idx(0, j, P)] = 1.0 + j as f64;
        }
        let floor = opts.phi_floor();
        x[l.idx(0, 7, PHI)] = 0.8 * floor;
        x[l.idx(0, 9, PHI)] = 0.3 * floor;
        x[l.idx(0, 10, PHI)] = 1e-9;
        let grid = Grid::column(12, 0.01, 5.0, 3e-4);
        let volume = |state: &[f64]| -> f64 {
            (0..12)
                .map(|j| state[l.idx(0, j, PHI)] * grid.volume(0, j))
                .sum()
        };
        let mut s = Stepper::new(disc, opts, 0.0, x.clone());
        let mut older = x.clone();
        older[l.idx(0, 7, PHI)] = 0.2 * floor;
        older[l.idx(0, 3, PHI)] = 0.5;
        s.prev.copy_from_slice(&older);
        s.prev2.copy_from_slice(&x);
        let before = [volume(&s.x), volume(&s.prev), volume(&s.prev2)];
        s.refill_deficits();
        let after = [volume(&s.x), volume(&s.prev), volume(&s.prev2)];
        for (a, b) in after.iter().zip(before) {
            assert!((a - b).abs() <= 1e-15 * b, "{after:?} {before:?}");
        }
        let k = l.idx(0, 7, PHI);
        assert_eq!((s.x[k], s.prev[k], s.prev2[k]), (0.0, 0.0, 0.0));
        assert_eq!(s.x[l.idx(0, 9, PHI)], 0.3 * floor);
        assert!(s.x[l.idx(0, 0, PHI)] < 0.58 && s.x[l.idx(0, 0, PHI)] > 0.58 * (1.0 - 1e-6));
        for (k, (a, b)) in s.x.iter().zip(&x).enumerate() {
            if k % l.nv != PHI {
                assert_eq!(a, b);
            }
        }
        assert_eq!(s.stats.refilled_cells, 1);
        // Nothing below the threshold: nothing changes.
        let kept = s.x.clone();
        s.refill_deficits();
        assert_eq!(s.x, kept);
        // No grains to take a deficit from: nothing changes either.
        let mut fluid = vec![0.0; l.len()];
        fluid[l.idx(0, 4, PHI)] = 0.8 * floor;
        s.x.copy_from_slice(&fluid);
        s.prev.copy_from_slice(&fluid);
        s.prev2.copy_from_slice(&fluid);
        s.refill_deficits();
        assert_eq!(s.x, fluid);
        assert_eq!(s.stats.refilled_cells, 1);
    }
}
