//! The discrete two-fluid equations: residual R(x) and Jacobian ∂R/∂x.
//!
//! Finite volumes on the staggered grid of [`super::layout`]. With the BDF
//! approximation ∂q/∂t ≈ c0 q + h_q (h_q from earlier steps), every equation
//! is written as R = 0 per unit volume of its control volume:
//!
//! - solid mass, cell:  ∂φ/∂t + Σ_faces ±A φ^up u^s_n / V
//! - mixture, cell:     Σ_faces ±A [φ^up u^s_n + (1-φ^up) u^f_n] / V
//!   (replaced by p = 0 in the reference cell, the pressure datum)
//! - plastic fraction:  ∂φ_pl/∂t + u^s·∇φ_pl (upwind) + φ_pl δ ‖D^s‖      (2.21)
//! - shear pressure:    ∂p_ss/∂t + u^s·∇p_ss (upwind) - K2 φ ‖D^s‖ (p_∞ - p_ss)  (2.23)
//! - solid momentum, face n:
//!   ρs φ^c (∂u^s_n/∂t + u^s·∇u^s_n) - φ^w Δρ g_n - β (u^f_n - u^s_n)
//!   + ∂_n P + φ^c ∂_n p - (∇·τ^s)_n                                     (2.4)
//! - fluid momentum, face n:
//!   ρf (1-φ^c)(∂u^f_n/∂t + u^f·∇u^f_n) + β (u^f_n - u^s_n)
//!   + (1-φ^c) ∂_n p - (∇·τ^f)_n                                         (2.5)
//!
//! φ^up is the upwind (donor) fraction, φ^c the volume-weighted content of the
//! face control volume, φ^w the content that weighs on the face (the half of
//! a cell facing against gravity holds no more than the cell beyond it, so a
//! partly filled cell rests on its lower face; see docs/NUMERICS.md §3).
//! Stresses: τ = 2 η dev(D); normal components at cells, shear at corners.
//!
//! Every quantity is a [`Lin`] so the same code yields the Jacobian.

use super::layout::{Layout, P, P_SS, PHI, PHI_PL, UF, US, VF, VS};
use super::lin::{Lin, Sink, WindowedSink, emit, emit_product};
use crate::closures::{Closures, strain};
use crate::mesh::Grid;
use crate::numerics::Numerics;
use rayon::prelude::*;
use std::ops::Range;

/// Rows beyond a residual window whose cell and corner quantities are
/// computed: its residuals read them one row away (the test
/// `windowed_residual_equals_full_residual_in_its_rows` fails with 0), and
/// one more is a margin.
const HALO: usize = 2;

/// Grids with fewer cells are assembled on one thread: below this a
/// parallel pass costs more in start-up than it saves.
const PARALLEL_CELLS: usize = 256;

/// Rows of cells per window of a parallel assembly, at the fewest on average.
const WINDOW_ROWS: usize = 4;

/// Content difference below which |φ_lo - φ_hi| is smoothed in the
/// positivity correction of the upwind donor (docs/NUMERICS.md §6 item 4).
const DONOR_EPS: f64 = 1e-12;

/// The time-derivative approximation ∂q/∂t ≈ c0 q + hist\[q\] for one step.
#[derive(Clone, Debug)]
pub struct Bdf {
    pub c0: f64,
    pub hist: Vec<f64>,
}

/// The discrete problem of one stage (settling or avalanche).
#[derive(Clone, Debug)]
pub struct Discretisation {
    pub grid: Grid,
    pub layout: Layout,
    pub closures: Closures,
    /// Gravity (g_x, g_y) in the tilted frame [m s^-2].
    pub gravity: [f64; 2],
    /// Whether φ_pl evolves (off during settling: φ_pl frozen).
    pub dilatancy: bool,
    /// Drag floor that keeps the solid momentum regular where φ → 0
    /// [kg m^-3 s^-1] (`solver.beta_floor`).
    pub beta_floor: f64,
    /// Solid fraction below which a cell is dry: its shear-induced pressure
    /// relaxes to zero on `dry_time`, with the weight (1 - φ/φ_dry)²
    /// (`solver.dry_phi`, docs/NUMERICS.md §6 item 3). Without it, p_ss
    /// advected out of the bed surface into the ghost suspension (where
    /// the physical relaxation K2 φ ‖D‖ is nil) stays, and its gradient
    /// drives a spurious upward jet of ghost grains.
    pub dry_phi: f64,
    /// Relaxation time of p_ss in dry cells \[s\] (`solver.dry_time`); it
    /// must beat the advection of p_ss out of the surface cell, |u^s_y|/Δy.
    pub dry_time: f64,
    /// Scale of the dilute tail of the p_ss relaxation (0: off).
    pub dilute_phi: f64,
    /// The cell whose mixture equation is replaced by p = 0.
    pub p_ref_cell: (usize, usize),
    /// Particle pressure at or below which the frictional viscosity is
    /// explicit (see [`Discretisation::freeze_viscosity`]) \[Pa\].
    pub ghost_pressure: f64,
    /// Velocity over which upwinding switches donor smoothly [m s^-1].
    pub upwind_width: f64,
    /// The grid is one periodic column: x has a single cell that is its own
    /// neighbour, so every x-difference is identically zero and the terms
    /// built from one (x-fluxes, normal stresses on x-faces, shear stresses
    /// on y-faces, x-advection) cancel exactly. They are skipped.
    flat_x: bool,
}

/// The state an assembly reads, and whether it is residual-only
/// ([`Sink::JACOBIAN`] false): then every unknown is a constant.
#[derive(Clone, Copy)]
struct At<'a> {
    x: &'a [f64],
    values_only: bool,
}

impl std::ops::Index<usize> for At<'_> {
    type Output = f64;

    #[inline]
    fn index(&self, k: usize) -> &f64 {
        &self.x[k]
    }
}

/// Runs `f((k, row), a_k, b_k)` on every item of the consecutive rows of
/// `len` items of `a` and `b` (k the item's place in its row, rows numbered
/// from `first`), the rows shared among several threads if `par`. Each item
/// is computed by the same code either way, so the results do not depend
/// on `par`.
fn for_each_item<A: Send, B: Send>(
    a: &mut [A],
    b: &mut [B],
    (len, first): (usize, usize),
    par: bool,
    f: impl Fn((usize, usize), &mut A, &mut B) + Sync,
) {
    let row = |r: usize, a: &mut [A], b: &mut [B]| {
        for (k, (a, b)) in a.iter_mut().zip(b).enumerate() {
            f((k, first + r), a, b);
        }
    };
    if par {
        a.par_chunks_mut(len)
            .zip(b.par_chunks_mut(len))
            .enumerate()
            .for_each(|(r, (a, b))| row(r, a, b));
    } else {
        for (r, (a, b)) in a.chunks_mut(len).zip(b.chunks_mut(len)).enumerate() {
            row(r, a, b);
        }
    }
}

/// `windows` consecutive windows of the `ny` rows of cells, with about the
/// same number of Jacobian entries each where `entries_before(j)` (those in
/// the rows before row j) is known, else of the same number of rows.
fn balanced_windows(
    ny: usize,
    windows: usize,
    entries_before: impl Fn(usize) -> Option<usize>,
) -> Vec<Range<usize>> {
    let mut starts = vec![0];
    for w in 1..windows {
        let even = w * ny / windows;
        let start = match entries_before(ny) {
            Some(total) => {
                let share = |j: usize| entries_before(j).unwrap_or(0) * windows;
                (0..ny).find(|&j| share(j) >= w * total).unwrap_or(even)
            }
            None => even,
        };
        let last = starts[w - 1];
        starts.push(start.clamp(last + 1, ny - (windows - w)));
    }
    starts.push(ny);
    starts.windows(2).map(|s| s[0]..s[1]).collect()
}

/// Cell-centred quantities shared by several equations.
#[derive(Clone, Copy)]
struct CellQ {
    /// Particle pressure P = max(p_c + p_ss, P_min).
    p: Lin<4>,
    /// D_xx, D_yy per phase (0 solid, 1 fluid).
    dxx: [Lin<2>; 2],
    dyy: [Lin<2>; 2],
    /// ‖D^s‖.
    strain: Lin<24>,
    /// Viscosities per phase: ρs ν^s and η_eff (τ = 2 visc dev D).
    visc: [Lin<32>; 2],
    /// Deviatoric normal strain rates [phase][xx, yy].
    dev: [[Lin<4>; 2]; 2],
}

/// Corner quantities (x-face f, y-face g).
#[derive(Clone, Copy)]
struct CornerQ {
    dudy: [Lin<2>; 2],
    dvdx: [Lin<2>; 2],
    /// D_xy per phase.
    dxy: [Lin<4>; 2],
    /// Viscosities per phase: ρs ν^s and η_eff (τ_xy = 2 visc D_xy).
    visc: [Lin<48>; 2],
}

/// Cell-centre fields of a state (see [`Discretisation::cell_fields`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CellFields {
    /// Particle pressure P = max(p_c + p_ss, P_min) \[Pa\].
    pub p: Vec<f64>,
    /// ‖D^s‖ \[s^-1\].
    pub strain: Vec<f64>,
}

/// Scratch memory for an assembly, allocated once per grid.
pub struct Workspace {
    cells: Vec<CellQ>,
    corners: Vec<CornerQ>,
    /// ρs ν^s frozen at the reference (predicted) state, where the particle
    /// pressure is too small for an implicit frictional viscosity (see
    /// [`Discretisation::freeze_viscosity`]); `None` where ν^s is implicit.
    frozen_cells: Vec<Option<f64>>,
    frozen_corners: Vec<Option<f64>>,
    /// Whether the next `prepare` records the frozen viscosities (it
    /// lowers the flag).
    recording: bool,
    /// The residual of each window of a parallel assembly.
    window_r: Vec<Vec<f64>>,
}

impl Workspace {
    /// The next assembly records the frozen viscosities at its state, as
    /// [`Discretisation::freeze_viscosity`] there would, in the same pass
    /// (one `prepare` instead of two); the assemblies after it use them.
    pub fn freeze_next(&mut self) {
        self.recording = true;
    }

    pub fn new(grid: &Grid) -> Workspace {
        let cell = CellQ {
            p: Lin::cst(0.0),
            dxx: [Lin::cst(0.0); 2],
            dyy: [Lin::cst(0.0); 2],
            strain: Lin::cst(0.0),
            visc: [Lin::cst(0.0); 2],
            dev: [[Lin::cst(0.0); 2]; 2],
        };
        let corner = CornerQ {
            dudy: [Lin::cst(0.0); 2],
            dvdx: [Lin::cst(0.0); 2],
            dxy: [Lin::cst(0.0); 2],
            visc: [Lin::cst(0.0); 2],
        };
        let corners = grid.x.face_count() * (grid.ny() + 1);
        Workspace {
            cells: vec![cell; grid.cells()],
            corners: vec![corner; corners],
            frozen_cells: vec![None; grid.cells()],
            frozen_corners: vec![None; corners],
            recording: false,
            window_r: Vec::new(),
        }
    }
}

/// Axis of a face's normal.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Dir {
    X,
    Y,
}

/// Geometry of one momentum control volume (a face), for either axis.
struct Face {
    dir: Dir,
    /// Row of the unknown (solid slot; the fluid slot is +1).
    slot: usize,
    /// Cells below and above along the normal.
    lo: (usize, usize),
    hi: (usize, usize),
    /// Centre distance across the face.
    h: f64,
    /// Widths along the normal of the two cells.
    w_lo: f64,
    w_hi: f64,
    /// Width of the control volume along the tangential axis.
    t_width: f64,
    /// The two corners bounding the face along the tangential axis.
    corners: [usize; 2],
}

impl Discretisation {
    /// The discrete problem on `grid` with the regularisations of `numerics`.
    pub fn new(
        grid: Grid,
        closures: Closures,
        gravity: [f64; 2],
        dilatancy: bool,
        numerics: &Numerics,
    ) -> Self {
        let layout = Layout::new(&grid);
        let p_ref_cell = (0, grid.ny() - 1);
        Discretisation {
            ghost_pressure: numerics.ghost_pressure_factor * closures.p_min,
            upwind_width: numerics.upwind_width,
            beta_floor: numerics.beta_floor,
            dry_phi: numerics.dry_phi,
            dry_time: numerics.dry_time,
            dilute_phi: numerics.dilute_phi,
            flat_x: grid.is_column(),
            grid,
            layout,
            closures,
            gravity,
            dilatancy,
            p_ref_cell,
        }
    }

    #[inline]
    fn cx(&self) -> usize {
        self.grid.x.face_count()
    }

    #[inline]
    fn corner_index(&self, f: usize, g: usize) -> usize {
        g * self.cx() + (f % self.cx())
    }

    #[inline]
    fn cell_index(&self, i: usize, j: usize) -> usize {
        j * self.grid.nx() + i
    }

    /// u_x of `phase` (0 solid, 1 fluid) on x-face f of row j.
    #[inline]
    fn u(&self, x: At<'_>, f: usize, j: usize, phase: usize) -> Lin<1> {
        if self.grid.x.is_wall(f) {
            Lin::cst(0.0)
        } else {
            let k = self.layout.idx(f % self.grid.nx(), j, US + phase);
            self.unknown(x, k)
        }
    }

    /// u_y of `phase` on y-face g of column i.
    #[inline]
    fn v(&self, x: At<'_>, i: usize, g: usize, phase: usize) -> Lin<1> {
        if self.grid.y.is_wall(g) {
            Lin::cst(0.0)
        } else {
            let k = self.layout.idx(i, g - 1, VS + phase);
            self.unknown(x, k)
        }
    }

    #[inline]
    fn cell_var(&self, x: At<'_>, (i, j): (usize, usize), var: usize) -> Lin<1> {
        self.unknown(x, self.layout.idx(i, j, var))
    }

    /// Unknown `k` as a `Lin`: with its unit derivative, or as a constant in
    /// a residual-only assembly (every gradient is then empty, values are
    /// bit-identical).
    #[inline]
    fn unknown(&self, x: At<'_>, k: usize) -> Lin<1> {
        if x.values_only {
            Lin::cst(x[k])
        } else {
            Lin::var(k, x[k])
        }
    }

    /// The cell beyond `c` along `dir` in direction `step` (±1), if any.
    fn beyond(&self, dir: Dir, (i, j): (usize, usize), step: isize) -> Option<(usize, usize)> {
        match dir {
            Dir::X => {
                let n = self.grid.nx() as isize;
                let k = i as isize + step;
                if self.grid.x.periodic() {
                    Some((k.rem_euclid(n) as usize, j))
                } else if (0..n).contains(&k) {
                    Some((k as usize, j))
                } else {
                    None
                }
            }
            Dir::Y => {
                let k = j as isize + step;
                (0..self.grid.ny() as isize)
                    .contains(&k)
                    .then_some((i, k as usize))
            }
        }
    }

    /// Particle pressure P = max(p_c(φ, φ_pl) + p_ss, P_min) of a cell.
    fn particle_pressure(&self, x: At<'_>, c: (usize, usize)) -> Lin<4> {
        let phi = self.cell_var(x, c, PHI);
        let phi_pl = self.cell_var(x, c, PHI_PL);
        let p_ss = self.cell_var(x, c, P_SS);
        let pc = self.closures.contact_pressure(phi.v, phi_pl.v);
        let raw = pc.value + p_ss.v;
        if raw > self.closures.p_min {
            let mut p = Lin::cst(raw);
            p.grad(pc.d_phi, &phi)
                .grad(pc.d_phi_pl, &phi_pl)
                .grad(1.0, &p_ss);
            p
        } else {
            Lin::cst(self.closures.p_min)
        }
    }

    /// ‖D‖ from strain components, into `out`.
    fn strain_norm<const A: usize, const B: usize, const C: usize>(
        &self,
        dxx: &Lin<A>,
        dyy: &Lin<B>,
        dxy: &Lin<C>,
        out: &mut Lin<24>,
    ) {
        let n = strain::norm(self.closures.strain_rate, dxx.v, dyy.v, dxy.v);
        out.reset(n.value)
            .grad(n.d[0], dxx)
            .grad(n.d[1], dyy)
            .grad(n.d[2], dxy);
    }

    /// Solid viscosity ρs ν^s as a Lin of (‖D‖, P), or the frozen value,
    /// into `out`.
    fn solid_viscosity<const A: usize, const B: usize, const N: usize>(
        &self,
        strain: &Lin<A>,
        p: &Lin<B>,
        frozen: &mut Option<f64>,
        recording: bool,
        out: &mut Lin<N>,
    ) {
        let c = &self.closures;
        let nu = c.solid_viscosity(strain.v, p.v);
        let rho = c.material.rho_s;
        if recording {
            *frozen = (p.v <= self.ghost_pressure).then_some(rho * nu.value);
        }
        if let Some(value) = *frozen {
            out.reset(value);
            return;
        }
        out.reset(rho * nu.value)
            .grad(rho * nu.d_strain, strain)
            .grad(rho * nu.d_p, p);
    }

    /// Records, at the reference state `x_ref` (the step's predictor), the
    /// frictional viscosity of every location where the particle pressure sits
    /// near its floor, P ≤ `solver.ghost_pressure_factor` × P_min (10 P_min):
    /// the suspension before contacts form and
    /// the clear fluid above the bed. There ν^s = μ P_min / ‖D‖ (capped) is
    /// a stiff function of ‖D‖ that carries no stress worth resolving, and its
    /// tangent makes Newton wander. Assemblies until the next call use these
    /// values as constants. Everywhere else, in the whole bed, ν^s is fully
    /// implicit with its exact Jacobian (docs/NUMERICS.md §3 item 3, §6 item 2).
    pub fn freeze_viscosity(&self, x_ref: &[f64], ws: &mut Workspace) {
        let at = At {
            x: x_ref,
            values_only: false,
        };
        ws.freeze_next();
        self.prepare(at, ws, 0..self.grid.ny(), false);
    }

    /// The particle pressure P and the solid strain-rate norm ‖D^s‖ at the
    /// cell centres of state `x` (indexed j nx + i) in the rows of cells
    /// `rows` (NaN elsewhere), computed by the same operators as the
    /// residual, so that diagnostics agree with the solver at walls and on
    /// graded grids.
    pub fn cell_fields(
        &self,
        x: &[f64],
        ws: &mut Workspace,
        rows: std::ops::Range<usize>,
    ) -> CellFields {
        let at = At {
            x,
            values_only: true,
        };
        self.prepare(at, ws, rows.clone(), false);
        let nx = self.grid.nx();
        let mut f = CellFields {
            p: vec![f64::NAN; ws.cells.len()],
            strain: vec![f64::NAN; ws.cells.len()],
        };
        for k in rows.start * nx..rows.end * nx {
            f.p[k] = ws.cells[k].p.v;
            f.strain[k] = ws.cells[k].strain.v;
        }
        f
    }

    /// Fluid effective dynamic viscosity as a Lin of (φ, ‖D^s‖, P), into `out`.
    fn fluid_viscosity<const A: usize, const B: usize, const C: usize, const N: usize>(
        &self,
        phi: &Lin<A>,
        strain: &Lin<B>,
        p: &Lin<C>,
        out: &mut Lin<N>,
    ) {
        let eta = self.closures.fluid_viscosity(phi.v, strain.v, p.v);
        out.reset(eta.value)
            .grad(eta.d_phi, phi)
            .grad(eta.d_strain, strain)
            .grad(eta.d_p, p);
    }

    /// Interpolates a cell quantity to corner (f, g) with the axes' weights.
    fn corner_interp<const N: usize, const M: usize>(
        &self,
        f: usize,
        g: usize,
        get: impl Fn((usize, usize)) -> Lin<M>,
        out: &mut Lin<N>,
    ) {
        let (xl, xh) = self.grid.x.neighbours(f);
        let (wxl, wxh) = self.grid.x.interp_weights(f);
        let (yl, yh) = self.grid.y.neighbours(g);
        let (wyl, wyh) = self.grid.y.interp_weights(g);
        out.reset(0.0);
        // In a flat x both x-neighbours are the one cell.
        let xs = if self.flat_x {
            [(xl, 1.0), (None, 0.0)]
        } else {
            [(xl, wxl), (xh, wxh)]
        };
        for (ci, wx) in xs {
            for (cj, wy) in [(yl, wyl), (yh, wyh)] {
                if let (Some(i), Some(j)) = (ci, cj) {
                    let w = wx * wy;
                    if w != 0.0 {
                        out.add(w, &get((i, j)));
                    }
                }
            }
        }
    }

    /// Computes the cell and corner quantities of `ws` at state `x`, in the
    /// rows of cells `rows` (all of them in a full assembly) and the halo
    /// of [`HALO`] rows around them, row by row on several threads if `par`.
    fn prepare(&self, x: At<'_>, ws: &mut Workspace, rows: Range<usize>, par: bool) {
        let (nx, ny, cx) = (self.grid.nx(), self.grid.ny(), self.cx());
        let around = |h: usize, extra: usize| {
            rows.start.saturating_sub(h)..(rows.end + h + extra).min(ny + extra)
        };
        let recording = std::mem::take(&mut ws.recording);
        let Workspace {
            cells,
            corners,
            frozen_cells,
            frozen_corners,
            ..
        } = ws;
        let (cell_rows, corner_rows) = (around(HALO, 0), around(HALO, 1));
        let in_cells = cell_rows.start * nx..cell_rows.end * nx;
        let in_corners = corner_rows.start * cx..corner_rows.end * cx;
        let (cell_rows, corner_rows) = ((nx, cell_rows.start), (cx, corner_rows.start));
        // Particle pressure and normal strain rates.
        for_each_item(
            &mut cells[in_cells.clone()],
            &mut frozen_cells[in_cells.clone()],
            cell_rows,
            par,
            |(i, j), q, _| self.cell_rates(x, q, i, j),
        );
        // Corners: shear rates and viscosities.
        let cells_now: &[CellQ] = cells;
        for_each_item(
            &mut corners[in_corners.clone()],
            &mut frozen_corners[in_corners],
            corner_rows,
            par,
            |(f, g), q, frozen| self.corner(x, cells_now, f, g, q, frozen, recording),
        );
        // Cells: strain-rate norm, viscosities and deviatoric rates.
        let corners_now: &[CornerQ] = corners;
        for_each_item(
            &mut cells[in_cells.clone()],
            &mut frozen_cells[in_cells],
            cell_rows,
            par,
            |c, q, frozen| self.cell_stress(x, corners_now, q, frozen, recording, c),
        );
    }

    /// Particle pressure and normal strain rates of cell (i, j) into `q`.
    fn cell_rates(&self, x: At<'_>, q: &mut CellQ, i: usize, j: usize) {
        q.p = self.particle_pressure(x, (i, j));
        let dx = self.grid.x.width(i);
        let dy = self.grid.y.width(j);
        for ph in 0..2 {
            if self.flat_x {
                q.dxx[ph].reset(0.0);
            } else {
                q.dxx[ph].set_comb(&[
                    (1.0 / dx, &self.u(x, i + 1, j, ph)),
                    (-1.0 / dx, &self.u(x, i, j, ph)),
                ]);
            }
            q.dyy[ph].set_comb(&[
                (1.0 / dy, &self.v(x, i, j + 1, ph)),
                (-1.0 / dy, &self.v(x, i, j, ph)),
            ]);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn corner(
        &self,
        x: At<'_>,
        cells: &[CellQ],
        f: usize,
        g: usize,
        out: &mut CornerQ,
        frozen: &mut Option<f64>,
        recording: bool,
    ) {
        let hy = self.grid.y.centre_distance(g);
        let hx = self.grid.x.centre_distance(f);
        let (yl, yh) = self.grid.y.neighbours(g);
        let (xl, xh) = self.grid.x.neighbours(f);
        let CornerQ {
            dudy,
            dvdx,
            dxy,
            visc,
        } = out;
        for ph in 0..2 {
            let below = yl.map_or(Lin::cst(0.0), |j| self.u(x, f, j, ph));
            let above = yh.map_or(Lin::cst(0.0), |j| self.u(x, f, j, ph));
            dudy[ph].set_comb(&[(1.0 / hy, &above), (-1.0 / hy, &below)]);
            if self.flat_x {
                dvdx[ph].reset(0.0);
            } else {
                let left = xl.map_or(Lin::cst(0.0), |i| self.v(x, i, g, ph));
                let right = xh.map_or(Lin::cst(0.0), |i| self.v(x, i, g, ph));
                dvdx[ph].set_comb(&[(1.0 / hx, &right), (-1.0 / hx, &left)]);
            }
            dxy[ph].set_comb(&[(0.5, &dudy[ph]), (0.5, &dvdx[ph])]);
        }
        let at = |c: (usize, usize)| &cells[self.cell_index(c.0, c.1)];
        let (mut dxx, mut dyy) = (Lin::<8>::cst(0.0), Lin::<8>::cst(0.0));
        let (mut p, mut phi) = (Lin::<16>::cst(0.0), Lin::<4>::cst(0.0));
        self.corner_interp(f, g, |c| at(c).dxx[0], &mut dxx);
        self.corner_interp(f, g, |c| at(c).dyy[0], &mut dyy);
        self.corner_interp(f, g, |c| at(c).p, &mut p);
        self.corner_interp(f, g, |c| self.cell_var(x, c, PHI), &mut phi);
        let mut strain = Lin::cst(0.0);
        self.strain_norm(&dxx, &dyy, &dxy[0], &mut strain);
        self.solid_viscosity(&strain, &p, frozen, recording, &mut visc[0]);
        self.fluid_viscosity(&phi, &strain, &p, &mut visc[1]);
    }

    /// ‖D^s‖ and the normal stresses of cell (i, j) into `q`, from the
    /// corners around it.
    fn cell_stress(
        &self,
        x: At<'_>,
        corners: &[CornerQ],
        q: &mut CellQ,
        frozen: &mut Option<f64>,
        recording: bool,
        (i, j): (usize, usize),
    ) {
        let nx = self.grid.nx();
        let ip = if self.grid.x.periodic() {
            (i + 1) % nx
        } else {
            i + 1
        };
        let cs = [
            self.corner_index(i, j),
            self.corner_index(ip, j),
            self.corner_index(i, j + 1),
            self.corner_index(ip, j + 1),
        ];
        // In a flat x the left and right corners are the same ones.
        let (cs, w) = if self.flat_x {
            (&[cs[0], cs[2]][..], 0.25)
        } else {
            (&cs[..], 0.125)
        };
        let mut dxy = [Lin::<16>::cst(0.0); 2];
        for &c in cs {
            let corner = &corners[c];
            for ph in 0..2 {
                dxy[ph].add(w, &corner.dudy[ph]).add(w, &corner.dvdx[ph]);
            }
        }
        self.strain_norm(&q.dxx[0], &q.dyy[0], &dxy[0], &mut q.strain);
        self.solid_viscosity(&q.strain, &q.p, frozen, recording, &mut q.visc[0]);
        let phi = self.cell_var(x, (i, j), PHI);
        self.fluid_viscosity(&phi, &q.strain, &q.p, &mut q.visc[1]);
        for ph in 0..2 {
            for (n, k) in [strain::DEV_XX, strain::DEV_YY].into_iter().enumerate() {
                q.dev[ph][n].set_comb(&[(k[0], &q.dxx[ph]), (k[1], &q.dyy[ph])]);
            }
        }
    }

    /// Face geometry of x-face f in row j.
    fn x_face(&self, f: usize, j: usize) -> Face {
        let (lo, hi) = self.grid.x.neighbours(f);
        let (lo, hi) = (lo.expect("interior face"), hi.expect("interior face"));
        Face {
            dir: Dir::X,
            slot: self.layout.idx(f % self.grid.nx(), j, US),
            lo: (lo, j),
            hi: (hi, j),
            h: self.grid.x.centre_distance(f),
            w_lo: self.grid.x.width(lo),
            w_hi: self.grid.x.width(hi),
            t_width: self.grid.y.width(j),
            corners: [self.corner_index(f, j), self.corner_index(f, j + 1)],
        }
    }

    /// Face geometry of y-face g in column i.
    fn y_face(&self, i: usize, g: usize) -> Face {
        let nx = self.grid.nx();
        let ip = if self.grid.x.periodic() {
            (i + 1) % nx
        } else {
            i + 1
        };
        Face {
            dir: Dir::Y,
            slot: self.layout.idx(i, g - 1, VS),
            lo: (i, g - 1),
            hi: (i, g),
            h: self.grid.y.centre_distance(g),
            w_lo: self.grid.y.width(g - 1),
            w_hi: self.grid.y.width(g),
            t_width: self.grid.x.width(i),
            corners: [self.corner_index(i, g), self.corner_index(ip, g)],
        }
    }

    /// Content of a face control volume that weighs on the face, φ^w.
    fn weight_content(&self, x: At<'_>, face: &Face) -> Lin<4> {
        let g = match face.dir {
            Dir::X => self.gravity[0],
            Dir::Y => self.gravity[1],
        };
        let phi =
            |c: Option<(usize, usize)>| c.map_or(Lin::<1>::cst(0.0), |c| self.cell_var(x, c, PHI));
        let min = |a: &Lin<1>, b: &Lin<1>| if a.v <= b.v { *a } else { *b };
        let lo = phi(Some(face.lo));
        let hi = phi(Some(face.hi));
        let mut w = Lin::<4>::cst(0.0);
        if g < 0.0 {
            // Gravity towards -n: the upper half of a cell is capped by the cell above it.
            let above_hi = phi(self.beyond(face.dir, face.hi, 1));
            w.add(0.5 * face.w_lo, &min(&lo, &hi));
            w.add(face.w_hi, &hi);
            w.add(-0.5 * face.w_hi, &min(&hi, &above_hi));
        } else if g > 0.0 {
            let below_lo = phi(self.beyond(face.dir, face.lo, -1));
            w.add(face.w_lo, &lo);
            w.add(-0.5 * face.w_lo, &min(&lo, &below_lo));
            w.add(0.5 * face.w_hi, &min(&hi, &lo));
        } else {
            w.add(0.5 * face.w_lo, &lo);
            w.add(0.5 * face.w_hi, &hi);
        }
        Lin::comb(&[(2.0 / (face.w_lo + face.w_hi), &w)])
    }

    /// Tangential velocity of `phase` averaged onto a face (4 neighbours).
    fn tangential_velocity(&self, x: At<'_>, face: &Face, phase: usize) -> Lin<4> {
        let mut out = Lin::cst(0.0);
        match face.dir {
            Dir::X => {
                // v on the y-faces j, j+1 of the cells left and right of the x-face.
                let j = face.lo.1;
                // In a flat x the cells left and right are the one cell.
                let (cs, w) = if self.flat_x {
                    (&[face.lo.0][..], 0.5)
                } else {
                    (&[face.lo.0, face.hi.0][..], 0.25)
                };
                for &c in cs {
                    for g in [j, j + 1] {
                        out.add(w, &self.v(x, c, g, phase));
                    }
                }
            }
            Dir::Y => {
                let i = face.lo.0;
                for row in [face.lo.1, face.hi.1] {
                    for f in [i, i + 1] {
                        out.add(0.25, &self.u(x, f, row, phase));
                    }
                }
            }
        }
        out
    }

    /// Emits the two momentum residuals of one face.
    fn momentum<S: Sink>(
        &self,
        x: At<'_>,
        bdf: &Bdf,
        ws: &Workspace,
        face: &Face,
        r: &mut [f64],
        sink: &mut S,
    ) {
        let c = &self.closures;
        let m = &c.material;
        let (n_axis, g_n) = match face.dir {
            Dir::X => (0, self.gravity[0]),
            Dir::Y => (1, self.gravity[1]),
        };
        let lo = &ws.cells[self.cell_index(face.lo.0, face.lo.1)];
        let hi = &ws.cells[self.cell_index(face.hi.0, face.hi.1)];
        let phi_lo = self.cell_var(x, face.lo, PHI);
        let phi_hi = self.cell_var(x, face.hi, PHI);
        let phi_c: Lin<2> = Lin::comb(&[
            (face.w_lo / (face.w_lo + face.w_hi), &phi_lo),
            (face.w_hi / (face.w_lo + face.w_hi), &phi_hi),
        ]);
        // A round-off negative content (empty cells) weighs as its magnitude,
        // so that it settles like positive ghost content instead of rising
        // to the top wall and accumulating there (measured: the top cell
        // drifted to φ = -1e-5 while settling at tolerance 1e-3).
        let phi_w = {
            let w = self.weight_content(x, face);
            if w.v < 0.0 {
                Lin::comb(&[(-1.0, &w)])
            } else {
                w
            }
        };
        let us = self.unknown(x, face.slot);
        let uf = self.unknown(x, face.slot + 1);
        let slip_n: Lin<2> = Lin::comb(&[(1.0, &uf), (-1.0, &us)]);
        // Tangential velocities of both phases on the face (drag's slip,
        // advection).
        let tangential = [
            self.tangential_velocity(x, face, 0),
            self.tangential_velocity(x, face, 1),
        ];
        let slip_t = tangential[1].v - tangential[0].v;
        let slip = (slip_n.v * slip_n.v + slip_t * slip_t).sqrt();
        let drag = c.drag(phi_c.v, slip);
        let mut beta = Lin::<4>::cst(drag.value + self.beta_floor);
        beta.grad(drag.d_phi, &phi_c);
        if slip > 0.0 {
            beta.grad(drag.d_slip * slip_n.v / slip, &slip_n);
        }
        let dp: Lin<2> = Lin::comb(&[
            (1.0 / face.h, &self.cell_var(x, face.hi, P)),
            (-1.0 / face.h, &self.cell_var(x, face.lo, P)),
        ]);
        let dpp: Lin<8> = Lin::comb(&[(1.0 / face.h, &hi.p), (-1.0 / face.h, &lo.p)]);
        let [c_lo, c_hi] = face.corners;
        let (q_lo, q_hi) = (&ws.corners[c_lo], &ws.corners[c_hi]);
        // The phase fractions of the face volume. A round-off negative φ
        // (|φ| ≤ 1e-6 is accepted in empty cells) counts as zero: with
        // φ < 0 the solid inertia c0 ρs φ is negative and outweighs the drag
        // floor at small steps, and the ghost solid velocity runs away
        // (seen: |u^s| ~ 1e6 m/s above a bed settled at tol 1e-3).
        let phi_m = if phi_c.v < 0.0 { Lin::cst(0.0) } else { phi_c };
        for phase in 0..2 {
            let row = face.slot + phase;
            let u = if phase == 0 { &us } else { &uf };
            let fraction: Lin<2> = if phase == 0 {
                phi_m
            } else {
                let mut f = Lin::cst(1.0);
                f.add(-1.0, &phi_m);
                f
            };
            let rho = if phase == 0 { m.rho_s } else { m.rho_f };
            // Acceleration: BDF time derivative plus advection.
            let mut accel = Lin::<16>::cst(bdf.hist[row]);
            accel.add(bdf.c0, u);
            let (dn, dt_lo, dt_hi) = match face.dir {
                Dir::X => (
                    Lin::<4>::comb(&[(0.5, &lo.dxx[phase]), (0.5, &hi.dxx[phase])]),
                    q_lo.dudy[phase],
                    q_hi.dudy[phase],
                ),
                Dir::Y => (
                    Lin::<4>::comb(&[(0.5, &lo.dyy[phase]), (0.5, &hi.dyy[phase])]),
                    q_lo.dvdx[phase],
                    q_hi.dvdx[phase],
                ),
            };
            let dt: Lin<4> = Lin::comb(&[(0.5, &dt_lo), (0.5, &dt_hi)]);
            // In a flat x, an x-face's cells are one cell (its normal
            // stresses cancel, ∂u/∂x = 0) and a y-face's corners are one
            // corner (its shear stresses cancel, ∂v/∂x = 0).
            let flat_normal = self.flat_x && face.dir == Dir::X;
            let flat_tangential = self.flat_x && face.dir == Dir::Y;
            if !flat_normal {
                accel.add_product(1.0, u, &dn);
            }
            if !flat_tangential {
                accel.add_product(1.0, &tangential[phase], &dt);
            }
            emit_product(r, sink, row, rho, &fraction, &accel);
            // Pore pressure gradient, (φ or 1-φ) ∂_n p.
            emit_product(r, sink, row, 1.0, &fraction, &dp);
            // Stress divergence: τ = 2 visc dev(D) at cells, 2 visc D_xy at corners.
            // The cells (normal stress) or corners (shear stress) on either
            // side, with their coefficients.
            if !flat_normal {
                for (cell, a) in [(hi, -2.0), (lo, 2.0)] {
                    let (visc, dev) = (&cell.visc[phase], &cell.dev[phase][n_axis]);
                    emit_product(r, sink, row, a / face.h, visc, dev);
                }
            }
            if !flat_tangential {
                for (corner, a) in [(q_hi, -2.0), (q_lo, 2.0)] {
                    let (visc, dxy) = (&corner.visc[phase], &corner.dxy[phase]);
                    emit_product(r, sink, row, a / face.t_width, visc, dxy);
                }
            }
            let drag_sign = if phase == 0 { -1.0 } else { 1.0 };
            emit_product(r, sink, row, drag_sign, &beta, &slip_n);
            if phase == 0 {
                emit(r, sink, row, -m.delta_rho() * g_n, &phi_w);
                emit(r, sink, row, 1.0, &dpp);
            }
        }
    }

    /// Weight of the lower cell in the smoothed upwind donor at velocity `v`:
    /// w = ½ (1 + tanh(v / v_ε)) and its derivative dw/dv. For |v| ≫ v_ε this
    /// is first-order upwinding; the smoothing keeps the discrete equations
    /// differentiable where a face velocity changes sign (a bed surface at
    /// rest), which a sharp switch turns into a chattering sliding mode.
    fn upwind_weight(&self, v: f64) -> (f64, f64) {
        let t = (v / self.upwind_width).tanh();
        (0.5 * (1.0 + t), 0.5 * (1.0 - t * t) / self.upwind_width)
    }

    /// Donor fraction and the solid and fluid volume fluxes through a face of
    /// area `area` (per unit span).
    fn fluxes(&self, x: At<'_>, face: &Face, area: f64) -> (Lin<8>, Lin<8>) {
        let us = self.unknown(x, face.slot);
        let uf = self.unknown(x, face.slot + 1);
        let phi_lo = self.cell_var(x, face.lo, PHI);
        let phi_hi = self.cell_var(x, face.hi, PHI);
        let (w, dw) = self.upwind_weight(us.v);
        // The smoothed donor w φ_lo + (1-w) φ_hi, less 2 w (1-w) |φ_lo - φ_hi|:
        // the plain blend gives the downstream cell's content to the flux
        // and drains an empty cell next to a full one where |u| ~ U_w; with
        // the correction the flux out of a cell never exceeds |u| times its
        // own content, and at u = 0 the donor is the emptier cell
        // (docs/NUMERICS.md §6 item 4). |Δ| is smoothed at Δ = 0 on DONOR_EPS.
        let diff = phi_lo.v - phi_hi.v;
        let root = (diff * diff + DONOR_EPS * DONOR_EPS).sqrt();
        let abs = root - DONOR_EPS;
        let d_abs = diff / root;
        let c = 2.0 * w * (1.0 - w);
        let dc = 2.0 * dw * (1.0 - 2.0 * w);
        let mut phi = Lin::<4>::cst(w * phi_lo.v + (1.0 - w) * phi_hi.v - c * abs);
        phi.grad(w - c * d_abs, &phi_lo)
            .grad(1.0 - w + c * d_abs, &phi_hi)
            .grad(dw * diff - dc * abs, &us);
        let mut one_minus = Lin::<4>::cst(1.0);
        one_minus.add(-1.0, &phi);
        let (mut fs, mut ff) = (Lin::cst(0.0), Lin::cst(0.0));
        fs.add_product(area, &phi, &us);
        ff.add_product(area, &one_minus, &uf);
        (fs, ff)
    }

    /// Emits the mass and mixture contributions of one face to its cells.
    fn face_fluxes<S: Sink>(&self, x: At<'_>, face: &Face, area: f64, r: &mut [f64], sink: &mut S) {
        let (fs, ff) = self.fluxes(x, face, area);
        let mut mix = fs;
        mix.add(1.0, &ff);
        for (cell, sign) in [(face.lo, 1.0), (face.hi, -1.0)] {
            let vol = self.grid.volume(cell.0, cell.1);
            emit(
                r,
                sink,
                self.layout.idx(cell.0, cell.1, PHI),
                sign / vol,
                &fs,
            );
            if cell != self.p_ref_cell {
                emit(
                    r,
                    sink,
                    self.layout.idx(cell.0, cell.1, P),
                    sign / vol,
                    &mix,
                );
            }
        }
    }

    /// Upwind advection u^s·∇q of φ_pl and p_ss at cell c, into `out`.
    fn advection(&self, x: At<'_>, c: (usize, usize), out: &mut [Lin<32>; 2]) {
        let (i, j) = c;
        for o in out.iter_mut() {
            o.reset(0.0);
        }
        // In a flat x, q has no x-gradient.
        let dirs = if self.flat_x {
            &[Dir::Y][..]
        } else {
            &[Dir::X, Dir::Y][..]
        };
        for &dir in dirs {
            let (u_lo, u_hi, h_lo, h_hi) = match dir {
                Dir::X => (
                    self.u(x, i, j, 0),
                    self.u(x, i + 1, j, 0),
                    self.grid.x.centre_distance(i),
                    self.grid.x.centre_distance(i + 1),
                ),
                Dir::Y => (
                    self.v(x, i, j, 0),
                    self.v(x, i, j + 1, 0),
                    self.grid.y.centre_distance(j),
                    self.grid.y.centre_distance(j + 1),
                ),
            };
            let vel: Lin<2> = Lin::comb(&[(0.5, &u_lo), (0.5, &u_hi)]);
            // Smoothed upwind: w (q_c - q_{c-1})/h_lo + (1-w) (q_{c+1} - q_c)/h_hi.
            let (w, dw) = self.upwind_weight(vel.v);
            let below = self.beyond(dir, c, -1);
            let above = self.beyond(dir, c, 1);
            for (k, var) in [PHI_PL, P_SS].into_iter().enumerate() {
                let own = self.cell_var(x, c, var);
                let mut slope = Lin::<8>::cst(0.0);
                if let Some(nb) = below {
                    let other = self.cell_var(x, nb, var);
                    let diff: Lin<2> = Lin::comb(&[(1.0 / h_lo, &own), (-1.0 / h_lo, &other)]);
                    slope.add(w, &diff);
                    slope.grad(dw * diff.v, &vel);
                }
                if let Some(nb) = above {
                    let other = self.cell_var(x, nb, var);
                    let diff: Lin<2> = Lin::comb(&[(1.0 / h_hi, &other), (-1.0 / h_hi, &own)]);
                    slope.add(1.0 - w, &diff);
                    slope.grad(-dw * diff.v, &vel);
                }
                out[k].add_product(1.0, &vel, &slope);
            }
        }
    }

    /// Assembles R(x) into `r` and ∂R/∂x into `sink`.
    pub fn assemble<S: Sink>(
        &self,
        x: &[f64],
        bdf: &Bdf,
        ws: &mut Workspace,
        r: &mut [f64],
        sink: &mut S,
    ) {
        self.assemble_rows(x, bdf, ws, r, sink, 0..self.grid.ny());
    }

    /// The residual of the unknowns of the cells in rows `rows` only (their
    /// y-momentum at the top faces included), bit-identical to those of a
    /// full [`Discretisation::assemble`]; the other entries of `r` are
    /// meaningless. Only the terms these rows reach are computed, so a
    /// window of a few rows costs a few rows' share of a full assembly.
    pub fn assemble_rows<S: Sink>(
        &self,
        x: &[f64],
        bdf: &Bdf,
        ws: &mut Workspace,
        r: &mut [f64],
        sink: &mut S,
        rows: Range<usize>,
    ) {
        let at = At {
            x,
            values_only: !S::JACOBIAN,
        };
        r.fill(0.0);
        self.prepare(at, ws, rows.clone(), false);
        self.add_terms(at, bdf, ws, r, sink, rows);
    }

    /// [`Discretisation::assemble`] on all threads of the pool: the cell and
    /// corner quantities row by row, then the equations of windows of rows,
    /// one window a thread, each into its own residual and part of `sink`.
    /// Every row's terms are summed in the same order whatever the windows,
    /// so the result is bit-identical to the single-thread assembly. The
    /// flat column and grids under 256 cells (`PARALLEL_CELLS`) are assembled
    /// on one thread.
    pub fn assemble_parallel<S: WindowedSink>(
        &self,
        x: &[f64],
        bdf: &Bdf,
        ws: &mut Workspace,
        r: &mut [f64],
        sink: &mut S,
    ) {
        let windows = if self.flat_x || self.grid.cells() < PARALLEL_CELLS {
            1
        } else {
            rayon::current_num_threads()
        };
        self.assemble_windows(x, bdf, ws, r, sink, windows);
    }

    /// [`Discretisation::assemble_parallel`] over `windows` windows of rows
    /// (at most one per 4 rows, `WINDOW_ROWS`; one window is the
    /// single-thread assembly).
    pub fn assemble_windows<S: WindowedSink>(
        &self,
        x: &[f64],
        bdf: &Bdf,
        ws: &mut Workspace,
        r: &mut [f64],
        sink: &mut S,
        windows: usize,
    ) {
        let ny = self.grid.ny();
        let windows = windows.min(ny / WINDOW_ROWS).max(1);
        if windows == 1 {
            return self.assemble(x, bdf, ws, r, sink);
        }
        let at = At {
            x,
            values_only: !S::JACOBIAN,
        };
        self.prepare(at, ws, 0..ny, true);
        let l = self.layout;
        let rows = balanced_windows(ny, windows, |j| sink.entries_before(l.idx(0, j, 0)));
        let unknowns: Vec<Range<usize>> = rows
            .iter()
            .map(|w| l.idx(0, w.start, 0)..l.idx(0, w.end, 0))
            .collect();
        let mut buffers = std::mem::take(&mut ws.window_r);
        buffers.resize_with(windows, Vec::new);
        let mut items: Vec<(&mut Vec<f64>, Range<usize>)> = buffers.iter_mut().zip(rows).collect();
        let (ws_now, n): (&Workspace, usize) = (ws, r.len());
        sink.fill_windows(&unknowns, &mut items, |(buffer, rows), part| {
            buffer.clear();
            buffer.resize(n, 0.0);
            self.add_terms(at, bdf, ws_now, buffer, part, rows.clone());
        });
        for (buffer, k) in buffers.iter().zip(unknowns) {
            r[k.clone()].copy_from_slice(&buffer[k]);
        }
        ws.window_r = buffers;
    }

    /// Adds the terms of the equations of rows `rows` to `r` and `sink`,
    /// from the cell and corner quantities of `ws`.
    fn add_terms<S: Sink>(
        &self,
        x: At<'_>,
        bdf: &Bdf,
        ws: &Workspace,
        r: &mut [f64],
        sink: &mut S,
        rows: Range<usize>,
    ) {
        let (nx, ny) = (self.grid.nx(), self.grid.ny());
        let c = &self.closures;
        // Faces: momentum, and fluxes into the cells.
        for j in rows.clone() {
            for f in 0..self.cx() {
                if self.grid.x.is_wall(f) {
                    continue;
                }
                let face = self.x_face(f, j);
                self.momentum(x, bdf, ws, &face, r, sink);
                // In a flat x the flux leaves and enters the same cell.
                if !self.flat_x {
                    self.face_fluxes(x, &face, self.grid.y.width(j), r, sink);
                }
            }
        }
        // Face g is the top face of cell g-1 (its y-momentum row) and
        // carries the fluxes between cells g-1 and g.
        for g in rows.start.max(1)..(rows.end + 1).min(ny) {
            for i in 0..nx {
                let face = self.y_face(i, g);
                self.momentum(x, bdf, ws, &face, r, sink);
                self.face_fluxes(x, &face, self.grid.x.width(i), r, sink);
            }
        }
        // Cells: time derivatives, sources, advection, dummies, datum.
        // Scratch quantities, rebuilt in place per cell.
        let mut adv = [Lin::<32>::cst(0.0); 2];
        let mut src = Lin::<40>::cst(0.0);
        for j in rows {
            for i in 0..nx {
                let cell = (i, j);
                let q = &ws.cells[self.cell_index(i, j)];
                for var in [PHI, PHI_PL, P_SS] {
                    let k = self.layout.idx(i, j, var);
                    r[k] += bdf.c0 * x[k] + bdf.hist[k];
                    sink.add(k, k as u32, bdf.c0);
                }
                let phi = self.cell_var(x, cell, PHI);
                let phi_pl = self.cell_var(x, cell, PHI_PL);
                let p_ss = self.cell_var(x, cell, P_SS);
                self.advection(x, cell, &mut adv);
                emit(r, sink, self.layout.idx(i, j, PHI_PL), 1.0, &adv[0]);
                emit(r, sink, self.layout.idx(i, j, P_SS), 1.0, &adv[1]);
                if self.dilatancy {
                    let s = c.plastic_source(phi.v, phi_pl.v, q.strain.v, q.p.v);
                    src.reset(s.value)
                        .grad(s.d_phi, &phi)
                        .grad(s.d_phi_pl, &phi_pl)
                        .grad(s.d_strain, &q.strain)
                        .grad(s.d_p, &q.p);
                    emit(r, sink, self.layout.idx(i, j, PHI_PL), -1.0, &src);
                }
                let s = c.shear_pressure_source(phi.v, q.strain.v, p_ss.v);
                src.reset(s.value)
                    .grad(s.d_phi, &phi)
                    .grad(s.d_strain, &q.strain)
                    .grad(s.d_p_ss, &p_ss);
                emit(r, sink, self.layout.idx(i, j, P_SS), -1.0, &src);
                // Dry cells: no grains, no shear-induced pressure.
                if phi.v < self.dry_phi {
                    let (dry_phi, dry_time) = (self.dry_phi, self.dry_time);
                    let gap = 1.0 - phi.v / dry_phi;
                    let k = self.layout.idx(i, j, P_SS);
                    r[k] += p_ss.v * gap * gap / dry_time;
                    sink.add(k, k as u32, gap * gap / dry_time);
                    let dphi = -2.0 * p_ss.v * gap / (dry_phi * dry_time);
                    sink.add(k, self.layout.idx(i, j, PHI) as u32, dphi);
                }
                if self.dilute_phi > 0.0 {
                    let (s_phi, dry_time) = (self.dilute_phi, self.dry_time);
                    let w = (-phi.v.max(0.0) / s_phi).exp();
                    let k = self.layout.idx(i, j, P_SS);
                    r[k] += p_ss.v * w / dry_time;
                    sink.add(k, k as u32, w / dry_time);
                    if phi.v > 0.0 {
                        let dphi = -p_ss.v * w / (s_phi * dry_time);
                        sink.add(k, self.layout.idx(i, j, PHI) as u32, dphi);
                    }
                }
                if cell == self.p_ref_cell {
                    let k = self.layout.idx(i, j, P);
                    r[k] += x[k];
                    sink.add(k, k as u32, 1.0);
                }
                for var in [US, UF, VS, VF] {
                    if self.layout.is_dummy(i, j, var) {
                        let k = self.layout.idx(i, j, var);
                        r[k] += x[k];
                        sink.add(k, k as u32, 1.0);
                    }
                }
            }
        }
    }

    /// Number of unknowns.
    pub fn len(&self) -> usize {
        self.layout.len()
    }

    pub fn is_empty(&self) -> bool {
        self.layout.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The donor never drains an empty cell: for every face velocity, the
    /// flux out of a cell is at most |u| times that cell's content.
    #[test]
    fn the_smoothed_donor_never_drains_an_empty_cell() {
        let grid = Grid::column(4, 4e-3, 1.0, 3e-4);
        let d = Discretisation::new(
            grid,
            Closures::montella2021(),
            [0.0, -9.81],
            false,
            &Numerics::default(),
        );
        let l = d.layout;
        let face = d.y_face(0, 2);
        for (lo, hi) in [(0.5, 0.0), (0.0, 0.5), (0.5, 1e-8), (1e-8, 0.5), (0.3, 0.3)] {
            for k in -60..=60 {
                let u = 1e-9 * (k as f64 / 10.0);
                let mut x = vec![0.0; l.len()];
                x[l.idx(0, 1, PHI)] = lo;
                x[l.idx(0, 2, PHI)] = hi;
                x[face.slot] = u;
                let at = At {
                    x: &x,
                    values_only: false,
                };
                let (fs, _) = d.fluxes(at, &face, 1.0);
                // fs > 0 carries grains up, out of the lower cell.
                let out_of_lo = fs.v.max(0.0);
                let out_of_hi = (-fs.v).max(0.0);
                assert!(
                    out_of_lo <= u.abs() * lo * (1.0 + 1e-12) + 1e-24,
                    "{lo} {hi} {u}"
                );
                assert!(
                    out_of_hi <= u.abs() * hi * (1.0 + 1e-12) + 1e-24,
                    "{lo} {hi} {u}"
                );
            }
        }
    }
}
