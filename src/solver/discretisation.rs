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
//! Stresses: τ = 2 η dev(D); normal components at cells, shear components
//! on the edges of the cells: D_xy on the edges along z (the *corners* of
//! the 2-D grid), and on a 3-D grid D_xz on the edges along y and D_yz on
//! those along x. Every operator is written per axis, so the column, the
//! 2-D box and a 3-D box are the same code; on a flat z the z-terms are
//! absent (docs/NUMERICS.md §13).
//!
//! Every quantity is a [`Lin`] so the same code yields the Jacobian.

use super::layout::{Layout, P, P_SS, PHI, PHI_PL, US, VS, WS};
use super::lin::{Lin, Sink, WindowedSink, emit, emit_product};
use crate::closures::{Closures, strain};
use crate::mesh::{Axis, Grid};
use crate::numerics::{AlongBedPressure, Numerics};
use rayon::prelude::*;
use std::ops::Range;

/// Rows beyond a residual window whose cell and edge quantities are
/// computed: its residuals read them one row away (the test
/// `windowed_residual_equals_full_residual_in_its_rows` fails with 0), and
/// one more is a margin. On a 3-D grid the edges' shear rates are computed
/// one row further, for the viscosities of the outermost edges.
const HALO: usize = 2;

/// Grids with fewer cells are assembled on one thread: below this a
/// parallel pass costs more in start-up than it saves.
const PARALLEL_CELLS: usize = 256;

/// Rows of cells per window of a parallel assembly, at the fewest on average.
const WINDOW_ROWS: usize = 4;

/// Content difference below which |φ_lo - φ_hi| is smoothed in the
/// positivity correction of the upwind donor (docs/NUMERICS.md §6 item 4).
const DONOR_EPS: f64 = 1e-12;

/// Change scale [-] below which the limiter of the along-bed reconstruction
/// is smoothed (docs/NUMERICS.md §2, "Face contents").
const LIMITER_EPS: f64 = 1e-9;

/// Content [-] added to the upper side of the ratio of the corner scale of
/// the solid's shear rate across a bed surface
/// ([`Discretisation::surface_scale`]): over cells of round-off content
/// (clear fluid, |φ| ≤ 1e-6 accepted) the rate is left as it is.
const SURFACE_EPS: f64 = 1e-6;

/// The limited change of a content over its cell, from its changes towards
/// the upstream cell (`a`) and towards the face's other cell (`b`), both
/// over one width of the cell: L = m(ab) (a + b) / (a² + b² + ε²), with
/// m(q) = ½ (q + √(q² + ε⁴)) a smoothed max(q, 0). For ab ≫ ε² this is van
/// Albada's limiter, |L| ≤ 1.21 min(|a|, |b|), L = a where a = b; for
/// ab < 0 (the cell an extremum) it vanishes. Where |a|, |b| ≲ ε it is the
/// central (a + b)/2, a change of O(ε) in the contents of empty cells.
/// Smooth everywhere, for Newton. Returns (L, ∂L/∂a, ∂L/∂b).
fn limited_change(a: f64, b: f64) -> (f64, f64, f64) {
    let (e2, q) = (LIMITER_EPS * LIMITER_EPS, a * b);
    let root = (q * q + e2 * e2).sqrt();
    let (m, dm) = (0.5 * (q + root), 0.5 * (1.0 + q / root));
    let den = a * a + b * b + e2;
    let num = m * (a + b);
    let l = num / den;
    let da = (dm * b * (a + b) + m) / den - l * 2.0 * a / den;
    let db = (dm * a * (a + b) + m) / den - l * 2.0 * b / den;
    (l, da, db)
}

/// Weight of the lower cell in an upwind donor smoothed over `width` at
/// velocity `v`, w = ½ (1 + tanh(v / width)), and its derivative dw/dv.
fn smoothed_upwind(v: f64, width: f64) -> (f64, f64) {
    let t = (v / width).tanh();
    (0.5 * (1.0 + t), 0.5 * (1.0 - t * t) / width)
}

/// A cell (i, j, k).
type Cell = (usize, usize, usize);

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
    pub p_ref_cell: (usize, usize, usize),
    /// Particle pressure at or below which the frictional viscosity is
    /// explicit (see [`Discretisation::freeze_viscosity`]) \[Pa\].
    pub ghost_pressure: f64,
    /// Velocity over which upwinding switches donor smoothly [m s^-1].
    pub upwind_width: f64,
    /// The same for the fluid's content on the fluid velocity [m s^-1].
    pub fluid_upwind_width: f64,
    /// Order of the face contents along the bed (x, z): 1, the donor cell;
    /// 2, its limited linear reconstruction (`solver.along_bed_order`).
    pub along_bed_order: usize,
    /// The particle pressure on the edges between cells side by side along
    /// the bed (`solver.along_bed_pressure`): harmonic if true, else linear.
    pub harmonic_pressure: bool,
    /// The grid is one periodic column: x has a single cell that is its own
    /// neighbour, so every x-difference is identically zero and the terms
    /// built from one (x-fluxes, normal stresses on x-faces, shear stresses
    /// on y-faces, x-advection) cancel exactly. They are skipped.
    flat_x: bool,
    /// z is flat ([`Grid::is_flat_z`]): no z-faces, no span-wise velocities,
    /// no edges along x or y; the z-terms are absent.
    flat_z: bool,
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
    /// D_xx, D_yy, D_zz per phase (0 solid, 1 fluid); D_zz on a 3-D grid only.
    dxx: [Lin<2>; 2],
    dyy: [Lin<2>; 2],
    dzz: [Lin<2>; 2],
    /// ‖D^s‖ (at most 28 entries on a flat z; 6 + 24 + 16 + 24 = 70 on a
    /// 3-D grid: its normal rates and the three families' shear averaged
    /// from four edges each).
    strain: Lin<72>,
    /// Viscosities per phase: ρs ν^s and η_eff (τ = 2 visc dev D); ‖D^s‖,
    /// P and φ.
    visc: [Lin<80>; 2],
    /// Deviatoric normal strain rates [phase][xx, yy, zz] (zz: 3-D only).
    dev: [[Lin<6>; 3]; 2],
}

/// The quantities of one edge of the family of the axis pair (a, b): the
/// corners (x, y) of the 2-D grid, and on a 3-D grid the edges (x, z) and
/// (y, z).
#[derive(Clone, Copy)]
struct EdgeQ {
    /// ∂u_a/∂b per phase (the solid's scaled above a bed surface when b
    /// is y: [`Discretisation::surface_scale`]; two velocities and the
    /// scale's two contents).
    da: [Lin<4>; 2],
    /// ∂u_b/∂a per phase (likewise when a is y).
    db: [Lin<4>; 2],
    /// D_ab per phase (one of da, db scaled at most: 4 + 2).
    d: [Lin<6>; 2],
    /// Viscosities per phase: ρs ν^s and η_eff (τ_ab = 2 visc D_ab); on a
    /// 3-D grid the strain norm (24 normal, 6 own, 2 × 24 averaged shear
    /// entries at most), P (16) and φ (4).
    visc: [Lin<104>; 2],
}

/// An axis of the grid, and the direction of a face's normal.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Dir {
    X,
    Y,
    Z,
}

/// A family of edges: the pair of axes (a, b) its shear component D_ab
/// couples. An edge of the family sits on face `fa` of axis a and face `fb`
/// of axis b, in cell `n` of the third axis.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Pair {
    Xy,
    Xz,
    Yz,
}

impl Pair {
    fn axes(self) -> (Dir, Dir) {
        match self {
            Pair::Xy => (Dir::X, Dir::Y),
            Pair::Xz => (Dir::X, Dir::Z),
            Pair::Yz => (Dir::Y, Dir::Z),
        }
    }

    /// The cell at place `a` on axis a, `b` on axis b and `n` on the third.
    fn cell(self, a: usize, b: usize, n: usize) -> Cell {
        match self {
            Pair::Xy => (a, b, n),
            Pair::Xz => (a, n, b),
            Pair::Yz => (n, a, b),
        }
    }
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
    /// The edges of each family, [`Pair`] order (the last two empty on a
    /// flat z).
    edges: [Vec<EdgeQ>; 3],
    /// ρs ν^s frozen at the reference (predicted) state, where the particle
    /// pressure is too small for an implicit frictional viscosity (see
    /// [`Discretisation::freeze_viscosity`]); `None` where ν^s is implicit.
    frozen_cells: Vec<Option<f64>>,
    frozen_edges: [Vec<Option<f64>>; 3],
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
            dzz: [Lin::cst(0.0); 2],
            strain: Lin::cst(0.0),
            visc: [Lin::cst(0.0); 2],
            dev: [[Lin::cst(0.0); 3]; 2],
        };
        let edge = EdgeQ {
            da: [Lin::cst(0.0); 2],
            db: [Lin::cst(0.0); 2],
            d: [Lin::cst(0.0); 2],
            visc: [Lin::cst(0.0); 2],
        };
        let counts = edge_counts(grid);
        Workspace {
            cells: vec![cell; grid.cells()],
            edges: counts.map(|n| vec![edge; n]),
            frozen_cells: vec![None; grid.cells()],
            frozen_edges: counts.map(|n| vec![None; n]),
            recording: false,
            window_r: Vec::new(),
        }
    }
}

/// Edges of each [`Pair`] family of `grid`.
fn edge_counts(grid: &Grid) -> [usize; 3] {
    let (cx, ny, nz) = (grid.x.face_count(), grid.ny(), grid.nz());
    if grid.is_flat_z() {
        [cx * (ny + 1) * nz, 0, 0]
    } else {
        let cz = grid.z.face_count();
        [cx * (ny + 1) * nz, cx * cz * ny, grid.nx() * cz * (ny + 1)]
    }
}

/// One tangential axis of a momentum control volume.
#[derive(Clone, Copy)]
struct Tangent {
    dir: Dir,
    /// Width of the control volume along it.
    width: f64,
    pair: Pair,
    /// The two edges bounding the face along it (indices in `pair`'s family).
    edges: [usize; 2],
    /// Whether the face's normal is the pair's first axis: ∂u_n/∂t is then
    /// the edges' `da`, else their `db`.
    normal_first: bool,
}

/// Geometry of one momentum control volume (a face), for any axis.
struct Face {
    dir: Dir,
    /// Row of the unknown (solid slot; the fluid slot is +1).
    slot: usize,
    /// Cells below and above along the normal.
    lo: Cell,
    hi: Cell,
    /// Centre distance across the face.
    h: f64,
    /// Widths along the normal of the two cells.
    w_lo: f64,
    w_hi: f64,
    /// The tangential axes: one on a flat z, two on a 3-D grid.
    tangents: [Option<Tangent>; 2],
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
        let p_ref_cell = (0, grid.ny() - 1, 0);
        Discretisation {
            ghost_pressure: numerics.ghost_pressure_factor * closures.p_min,
            upwind_width: numerics.upwind_width,
            fluid_upwind_width: numerics.fluid_upwind_width,
            along_bed_order: numerics.along_bed_order,
            harmonic_pressure: numerics.along_bed_pressure == AlongBedPressure::Harmonic,
            beta_floor: numerics.beta_floor,
            dry_phi: numerics.dry_phi,
            dry_time: numerics.dry_time,
            dilute_phi: numerics.dilute_phi,
            flat_x: grid.is_column(),
            flat_z: grid.is_flat_z(),
            grid,
            layout,
            closures,
            gravity,
            dilatancy,
            p_ref_cell,
        }
    }

    #[inline]
    fn axis(&self, d: Dir) -> &Axis {
        match d {
            Dir::X => &self.grid.x,
            Dir::Y => &self.grid.y,
            Dir::Z => &self.grid.z,
        }
    }

    #[inline]
    fn cx(&self) -> usize {
        self.grid.x.face_count()
    }

    #[inline]
    fn cz(&self) -> usize {
        self.grid.z.face_count()
    }

    /// Index of the edge (`fa`, `fb`, `n`) of family `pair`.
    #[inline]
    fn edge_index(&self, pair: Pair, fa: usize, fb: usize, n: usize) -> usize {
        match pair {
            Pair::Xy => (fb * self.grid.nz() + n) * self.cx() + fa % self.cx(),
            Pair::Xz => (n * self.cz() + fb % self.cz()) * self.cx() + fa % self.cx(),
            Pair::Yz => (fa * self.cz() + fb % self.cz()) * self.grid.nx() + n,
        }
    }

    /// The corner (x-face f, y-face g) of z-layer k: an edge of [`Pair::Xy`].
    #[inline]
    fn corner_index(&self, f: usize, g: usize, k: usize) -> usize {
        self.edge_index(Pair::Xy, f, g, k)
    }

    /// The cell of column c in row j.
    #[inline]
    fn cell_of(&self, c: usize, j: usize) -> Cell {
        if self.flat_z {
            (c, j, 0)
        } else {
            self.layout.cell(c, j)
        }
    }

    #[inline]
    fn cell_index(&self, (i, j, k): Cell) -> usize {
        (j * self.grid.nz() + k) * self.grid.nx() + i
    }

    /// u_x of `phase` (0 solid, 1 fluid) on x-face f of row j, layer k.
    #[inline(always)]
    fn u(&self, x: At<'_>, f: usize, j: usize, k: usize, phase: usize) -> Lin<1> {
        if self.grid.x.is_wall(f) {
            Lin::cst(0.0)
        } else {
            let c = (f % self.grid.nx(), j, k);
            self.unknown(x, self.layout.idx_at(c, US + phase))
        }
    }

    /// u_y of `phase` on y-face g of column i, layer k.
    #[inline(always)]
    fn v(&self, x: At<'_>, i: usize, g: usize, k: usize, phase: usize) -> Lin<1> {
        if self.grid.y.is_wall(g) {
            Lin::cst(0.0)
        } else {
            self.unknown(x, self.layout.idx_at((i, g - 1, k), VS + phase))
        }
    }

    /// u_z of `phase` on z-face e of column i, row j (zero on a flat z).
    #[inline(always)]
    fn w(&self, x: At<'_>, i: usize, j: usize, e: usize, phase: usize) -> Lin<1> {
        if self.flat_z || self.grid.z.is_wall(e) {
            Lin::cst(0.0)
        } else {
            let c = (i, j, e % self.grid.nz());
            self.unknown(x, self.layout.idx_at(c, WS + phase))
        }
    }

    #[inline]
    fn cell_var(&self, x: At<'_>, c: Cell, var: usize) -> Lin<1> {
        self.unknown(x, self.layout.idx_at(c, var))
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
    #[inline]
    fn beyond(&self, dir: Dir, (i, j, k): Cell, step: isize) -> Option<Cell> {
        // The place `at` + step on an axis of `n` cells.
        let along = |at: usize, n: usize, periodic: bool| {
            let (n, m) = (n as isize, at as isize + step);
            if periodic {
                Some(m.rem_euclid(n) as usize)
            } else if (0..n).contains(&m) {
                Some(m as usize)
            } else {
                None
            }
        };
        match dir {
            Dir::X => along(i, self.grid.nx(), self.grid.x.periodic()).map(|m| (m, j, k)),
            Dir::Y => along(j, self.grid.ny(), false).map(|m| (i, m, k)),
            Dir::Z => along(k, self.grid.nz(), self.grid.z.periodic()).map(|m| (i, j, m)),
        }
    }

    /// Particle pressure P = max(p_c(φ, φ_pl) + p_ss, P_min) of a cell.
    fn particle_pressure(&self, x: At<'_>, c: Cell) -> Lin<4> {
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

    /// ‖D‖ from the strain components of a flat z, into `out`.
    fn strain_norm<const A: usize, const B: usize, const C: usize, const N: usize>(
        &self,
        dxx: &Lin<A>,
        dyy: &Lin<B>,
        dxy: &Lin<C>,
        out: &mut Lin<N>,
    ) {
        let n = strain::norm(self.closures.strain_rate, dxx.v, dyy.v, dxy.v);
        out.reset(n.value)
            .grad(n.d[0], dxx)
            .grad(n.d[1], dyy)
            .grad(n.d[2], dxy);
    }

    /// ‖D‖ from the six strain components (D_xx, D_yy, D_zz) and (D_xy,
    /// D_xz, D_yz), into `out`.
    fn strain_norm_3d<const A: usize, const B: usize, const N: usize>(
        &self,
        normal: [&Lin<A>; 3],
        shear: [&Lin<B>; 3],
        out: &mut Lin<N>,
    ) {
        let c = [
            normal[0].v,
            normal[1].v,
            normal[2].v,
            shear[0].v,
            shear[1].v,
            shear[2].v,
        ];
        let n = strain::norm_3d(self.closures.strain_rate, c);
        out.reset(n.value);
        for (k, q) in normal.iter().enumerate() {
            out.grad(n.d[k], *q);
        }
        for (k, q) in shear.iter().enumerate() {
            out.grad(n.d[3 + k], *q);
        }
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
    /// cell centres of state `x` (indexed (j nz + k) nx + i) in the rows of cells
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
        let nx = self.layout.columns();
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

    /// Interpolates a cell quantity to the edge `(fa, fb, n)` of family
    /// `pair` with the axes' weights.
    fn edge_interp<const N: usize, const M: usize>(
        &self,
        pair: Pair,
        (fa, fb, n): (usize, usize, usize),
        get: impl Fn(Cell) -> Lin<M>,
        out: &mut Lin<N>,
    ) {
        let (a, b) = pair.axes();
        let (al, ah) = self.axis(a).neighbours(fa);
        let (wal, wah) = self.axis(a).interp_weights(fa);
        let (bl, bh) = self.axis(b).neighbours(fb);
        let (wbl, wbh) = self.axis(b).interp_weights(fb);
        out.reset(0.0);
        // In a flat x both x-neighbours are the one cell.
        let first = if a == Dir::X && self.flat_x {
            [(al, 1.0), (None, 0.0)]
        } else {
            [(al, wal), (ah, wah)]
        };
        for (ca, wa) in first {
            for (cb, wb) in [(bl, wbl), (bh, wbh)] {
                if let (Some(ia), Some(ib)) = (ca, cb) {
                    let w = wa * wb;
                    if w != 0.0 {
                        out.add(w, &get(pair.cell(ia, ib, n)));
                    }
                }
            }
        }
    }

    /// The solid D_q of the edges of family `q` (quantities `edges`)
    /// averaged onto `place` (a cell or an edge of another family), axis
    /// by axis: where both sit on faces or both in cells, the same one;
    /// where `place` is on a face and the family in cells, the cells
    /// either side weighted as [`Axis::interp_weights`] weighs them; where
    /// `place` is in a cell and the family on faces, the two faces of the
    /// cell, ½ each. A 3-D grid only. Four edges at most, of D_q's six
    /// entries each.
    fn shear_at(&self, edges: &[EdgeQ], q: Pair, place: &Place) -> Lin<24> {
        let (qa, qb) = q.axes();
        let on_q = |d: Dir| d == qa || d == qb;
        let candidates = DIRS.map(|d| {
            let (at, face) = (place.pos[d as usize], place.face[d as usize]);
            match (face, on_q(d)) {
                // The same face, or the same cell (a cell's place on the
                // family's third axis).
                (true, true) | (false, false) => [(Some(at), 1.0), (None, 0.0)],
                (true, false) => {
                    let (lo, hi) = self.axis(d).neighbours(at);
                    let (wl, wh) = self.axis(d).interp_weights(at);
                    [(lo, wl), (hi, wh)]
                }
                (false, true) => [(Some(at), 0.5), (Some(at + 1), 0.5)],
            }
        });
        let mut out = Lin::cst(0.0);
        for (cx, wx) in candidates[0] {
            for (cy, wy) in candidates[1] {
                for (cz, wz) in candidates[2] {
                    if let (Some(i), Some(j), Some(k)) = (cx, cy, cz) {
                        let w = wx * wy * wz;
                        if w != 0.0 {
                            let pos = [i, j, k];
                            let third = DIRS
                                .into_iter()
                                .find(|&d| !on_q(d))
                                .expect("a pair leaves one axis");
                            let e = self.edge_index(
                                q,
                                pos[qa as usize],
                                pos[qb as usize],
                                pos[third as usize],
                            );
                            out.add(w, &edges[e].d[0]);
                        }
                    }
                }
            }
        }
        out
    }

    /// The edge of family `pair` at place `m` of row `r` of its
    /// [`Workspace`] vector, as (fa, fb, n).
    fn edge_at(&self, pair: Pair, m: usize, r: usize) -> (usize, usize, usize) {
        match pair {
            Pair::Xy => (m % self.cx(), r, m / self.cx()),
            Pair::Xz => (m % self.cx(), m / self.cx(), r),
            Pair::Yz => (r, m / self.grid.nx(), m % self.grid.nx()),
        }
    }

    /// Computes the cell and edge quantities of `ws` at state `x`, in the
    /// rows of cells `rows` (all of them in a full assembly) and the halo
    /// of [`HALO`] rows around them, row by row on several threads if `par`.
    fn prepare(&self, x: At<'_>, ws: &mut Workspace, rows: Range<usize>, par: bool) {
        let (nx, ny, nz) = (self.grid.nx(), self.grid.ny(), self.grid.nz());
        let columns = self.layout.columns();
        let around = |h: usize, extra: usize| {
            rows.start.saturating_sub(h)..(rows.end + h + extra).min(ny + extra)
        };
        let recording = std::mem::take(&mut ws.recording);
        let Workspace {
            cells,
            edges,
            frozen_cells,
            frozen_edges,
            ..
        } = ws;
        let (cell_rows, corner_rows) = (around(HALO, 0), around(HALO, 1));
        let in_cells = cell_rows.start * columns..cell_rows.end * columns;
        // Items per row of each family, and the rows: corners and (y, z)
        // edges on y-faces, (x, z) edges in rows of cells.
        let per_row = [self.cx() * nz, self.cx() * self.cz(), nx * self.cz()];
        let family_rows = [corner_rows.clone(), cell_rows.clone(), corner_rows];
        // On a 3-D grid an edge's viscosity reads the other families' rates
        // a row away: their rates reach one row further.
        let rate_rows = if self.flat_z {
            family_rows.clone()
        } else {
            [
                around(HALO + 1, 1),
                around(HALO + 1, 0),
                around(HALO + 1, 1),
            ]
        };
        let families: &[Pair] = if self.flat_z {
            &[Pair::Xy]
        } else {
            &[Pair::Xy, Pair::Xz, Pair::Yz]
        };
        // Particle pressure and normal strain rates.
        for_each_item(
            &mut cells[in_cells.clone()],
            &mut frozen_cells[in_cells.clone()],
            (columns, cell_rows.start),
            par,
            |(c, j), q, _| self.cell_rates(x, q, self.cell_of(c, j)),
        );
        // Edges: shear rates (and on a flat z the viscosities, which need
        // no other family).
        let cells_now: &[CellQ] = cells;
        for &pair in families {
            let p = pair as usize;
            let (len, range) = (per_row[p], &rate_rows[p]);
            let span = range.start * len..range.end * len;
            for_each_item(
                &mut edges[p][span.clone()],
                &mut frozen_edges[p][span],
                (len, range.start),
                par,
                |(m, r), q, frozen| {
                    let at = self.edge_at(pair, m, r);
                    self.edge_rates(x, pair, at, q);
                    if self.flat_z {
                        self.corner_viscosity(x, cells_now, at, q, frozen, recording);
                    }
                },
            );
        }
        // On a 3-D grid the edges' viscosities, which read the shear rates
        // of the other two families.
        if !self.flat_z {
            for &pair in families {
                let p = pair as usize;
                let (len, range) = (per_row[p], &family_rows[p]);
                let span = range.start * len..range.end * len;
                let mut own = std::mem::take(&mut edges[p]);
                let others: &[Vec<EdgeQ>; 3] = edges;
                for_each_item(
                    &mut own[span.clone()],
                    &mut frozen_edges[p][span],
                    (len, range.start),
                    par,
                    |(m, r), q, frozen| {
                        let at = self.edge_at(pair, m, r);
                        self.edge_viscosity(x, cells_now, others, pair, at, q, frozen, recording);
                    },
                );
                edges[p] = own;
            }
        }
        // Cells: strain-rate norm, viscosities and deviatoric rates.
        let edges_now: &[Vec<EdgeQ>; 3] = edges;
        for_each_item(
            &mut cells[in_cells.clone()],
            &mut frozen_cells[in_cells],
            (columns, cell_rows.start),
            par,
            |(c, j), q, frozen| {
                let cell = self.cell_of(c, j);
                self.cell_stress(x, edges_now, q, frozen, recording, cell)
            },
        );
    }

    /// Particle pressure and normal strain rates of cell c into `q`.
    fn cell_rates(&self, x: At<'_>, q: &mut CellQ, c: Cell) {
        let (i, j, k) = c;
        q.p = self.particle_pressure(x, c);
        let dx = self.grid.x.width(i);
        let dy = self.grid.y.width(j);
        for ph in 0..2 {
            if self.flat_x {
                q.dxx[ph].reset(0.0);
            } else {
                q.dxx[ph].set_comb(&[
                    (1.0 / dx, &self.u(x, i + 1, j, k, ph)),
                    (-1.0 / dx, &self.u(x, i, j, k, ph)),
                ]);
            }
            q.dyy[ph].set_comb(&[
                (1.0 / dy, &self.v(x, i, j + 1, k, ph)),
                (-1.0 / dy, &self.v(x, i, j, k, ph)),
            ]);
            if !self.flat_z {
                let dz = self.grid.z.width(k);
                q.dzz[ph].set_comb(&[
                    (1.0 / dz, &self.w(x, i, j, k + 1, ph)),
                    (-1.0 / dz, &self.w(x, i, j, k, ph)),
                ]);
            }
        }
    }

    /// Shear rates of the edge `(fa, fb, n)` of family `pair` into `out`:
    /// ∂u_a/∂b from u_a either side of face fb, ∂u_b/∂a from u_b either
    /// side of face fa (zero beyond a wall: no slip); the solid's rate
    /// across a y-face scaled above a bed surface
    /// ([`Discretisation::surface_scale`]).
    fn edge_rates(
        &self,
        x: At<'_>,
        pair: Pair,
        (fa, fb, n): (usize, usize, usize),
        out: &mut EdgeQ,
    ) {
        match pair {
            Pair::Xy => self.shear_rates(
                pair,
                (fa, fb),
                out,
                |ph, cb| self.u(x, fa, cb, n, ph),
                |ph, ca| self.v(x, ca, fb, n, ph),
            ),
            Pair::Xz => self.shear_rates(
                pair,
                (fa, fb),
                out,
                |ph, cb| self.u(x, fa, n, cb, ph),
                |ph, ca| self.w(x, ca, n, fb, ph),
            ),
            Pair::Yz => self.shear_rates(
                pair,
                (fa, fb),
                out,
                |ph, cb| self.v(x, n, fa, cb, ph),
                |ph, ca| self.w(x, n, ca, fb, ph),
            ),
        }
        // The solid's rate across a y-face: ∂u^s_x/∂y (da) at a corner,
        // ∂u^s_z/∂y (db) at a (y, z) edge.
        let (fy, fo, along_y) = match pair {
            Pair::Xy => (fb, fa, true),
            Pair::Yz => (fa, fb, false),
            Pair::Xz => return,
        };
        if let Some(s) = self.surface_scale(x, pair, fy, fo, n) {
            let EdgeQ { da, db, d, .. } = out;
            let rate = if along_y { &mut da[0] } else { &mut db[0] };
            *rate = Lin::mul(&s, &*rate);
            d[0].set_comb(&[(0.5, &da[0]), (0.5, &db[0])]);
        }
    }

    /// The scale of the solid's shear rate across y-face `fy` at the edge of
    /// family `pair` on face `fo` of the pair's other axis, in cell `n` of
    /// the third. Per column of the edge (the cells either side of face
    /// `fo`; one at a wall) the ratio r = (2 φ_hi + ε)/φ_lo of the contents
    /// above and below the face (negative round-off as zero), ε =
    /// [`SURFACE_EPS`]; the scale is the larger ratio, and 1 (`None`) where
    /// any column's is at least 1 (always where φ_lo ≤ ε) or at a y-wall.
    /// Above a bed surface the rate then takes the dilute cell's velocity in
    /// proportion to its content: a few grains over a sheared surface are
    /// not dragged by the bed's frictional stress, nor do they shear the
    /// surface cell. Where the surface steps between the two columns (a
    /// scarp) the column without a surface at the face leaves the rate as
    /// it is (docs/NUMERICS.md §2, "The solid's shear across a bed
    /// surface").
    fn surface_scale(
        &self,
        x: At<'_>,
        pair: Pair,
        fy: usize,
        fo: usize,
        n: usize,
    ) -> Option<Lin<2>> {
        let (yl, yh) = self.grid.y.neighbours(fy);
        let (yl, yh) = (yl?, yh?);
        let (a, b) = pair.axes();
        let other = if a == Dir::Y { b } else { a };
        let (ol, oh) = self.axis(other).neighbours(fo);
        let content = |jy: usize, io: usize| {
            let c = if a == Dir::Y {
                pair.cell(jy, io, n)
            } else {
                pair.cell(io, jy, n)
            };
            let q = self.cell_var(x, c, PHI);
            if q.v < 0.0 { Lin::cst(0.0) } else { q }
        };
        let mut scale: Option<Lin<2>> = None;
        for io in [ol, oh].into_iter().flatten() {
            let (lo, hi) = (content(yl, io), content(yh, io));
            let num = 2.0 * hi.v + SURFACE_EPS;
            if num >= lo.v {
                return None;
            }
            let r = num / lo.v;
            if scale.as_ref().is_none_or(|s| r > s.v) {
                let mut s = Lin::cst(r);
                s.grad(2.0 / lo.v, &hi).grad(-r / lo.v, &lo);
                scale = Some(s);
            }
        }
        scale
    }

    /// [`Discretisation::edge_rates`] with `along(phase, cb)`, u_a on face
    /// fa of cell cb along b, and `across(phase, ca)`, u_b on face fb of
    /// cell ca along a.
    #[inline(always)]
    fn shear_rates(
        &self,
        pair: Pair,
        (fa, fb): (usize, usize),
        out: &mut EdgeQ,
        along: impl Fn(usize, usize) -> Lin<1>,
        across: impl Fn(usize, usize) -> Lin<1>,
    ) {
        let (a, b) = pair.axes();
        let hb = self.axis(b).centre_distance(fb);
        let ha = self.axis(a).centre_distance(fa);
        let (bl, bh) = self.axis(b).neighbours(fb);
        let (al, ah) = self.axis(a).neighbours(fa);
        let EdgeQ { da, db, d, .. } = out;
        let zero = Lin::cst(0.0);
        for ph in 0..2 {
            let below = bl.map_or(zero, |cb| along(ph, cb));
            let above = bh.map_or(zero, |cb| along(ph, cb));
            da[ph].set_comb(&[(1.0 / hb, &above), (-1.0 / hb, &below)]);
            if a == Dir::X && self.flat_x {
                db[ph].reset(0.0);
            } else {
                let left = al.map_or(zero, |ca| across(ph, ca));
                let right = ah.map_or(zero, |ca| across(ph, ca));
                db[ph].set_comb(&[(1.0 / ha, &right), (-1.0 / ha, &left)]);
            }
            d[ph].set_comb(&[(0.5, &da[ph]), (0.5, &db[ph])]);
        }
    }

    /// The particle pressure P on edge `at` of family `pair`, harmonic
    /// along the bed (`solver.along_bed_pressure` = "harmonic"): linear in
    /// y (across a bed surface, as [`Discretisation::edge_interp`]) and, in
    /// each row of cells, the weighted harmonic mean 1 / Σ_h (w_h / P_h) of
    /// the cells side by side along the bed (x, z), so that the contact
    /// pressure on an edge between a column with contacts and one without
    /// is that of the weaker side. A row with a wall beside it is linear,
    /// as in [`Discretisation::edge_interp`]; a row whose cells do not all
    /// hold a positive P adds nothing. Not for a flat x (the column).
    fn edge_pressure<'c>(
        &self,
        pair: Pair,
        (fa, fb, n): (usize, usize, usize),
        get: impl Fn(Cell) -> &'c Lin<4>,
        out: &mut Lin<16>,
    ) {
        let (a, b) = pair.axes();
        let sides = |d: Dir, f: usize| {
            let (lo, hi) = self.axis(d).neighbours(f);
            let (wl, wh) = self.axis(d).interp_weights(f);
            [(lo, wl), (hi, wh)]
        };
        let (sa, sb) = (sides(a, fa), sides(b, fb));
        out.reset(0.0);
        // The rows across y: the two sides of the y axis, or one row for an
        // edge along y (x-z faces).
        let rows = if a == Dir::Y || b == Dir::Y { 2 } else { 1 };
        for row in 0..rows {
            // The row's cells with their weights along the bed, and the
            // row's weight across y.
            let mut cells: [(Cell, f64); 4] = [((0, 0, 0), 0.0); 4];
            let (mut count, mut complete, mut wy) = (0, true, 1.0);
            for (ka, &(ia, wa)) in sa.iter().enumerate() {
                for (kb, &(ib, wb)) in sb.iter().enumerate() {
                    let (w_row, w_bed) = match (a, b) {
                        (Dir::Y, _) if ka == row => (wa, wb),
                        (_, Dir::Y) if kb == row => (wb, wa),
                        (Dir::Y, _) | (_, Dir::Y) => continue,
                        _ => (1.0, wa * wb),
                    };
                    wy = w_row;
                    if w_bed == 0.0 {
                        continue;
                    }
                    match (ia, ib) {
                        (Some(ia), Some(ib)) => {
                            cells[count] = (pair.cell(ia, ib, n), w_bed);
                            count += 1;
                        }
                        _ => complete = false,
                    }
                }
            }
            if wy == 0.0 || count == 0 {
                continue;
            }
            let cells = &cells[..count];
            if !complete {
                for &(c, w) in cells {
                    out.add(wy * w, get(c));
                }
                continue;
            }
            if cells.iter().any(|&(c, _)| get(c).v <= 0.0) {
                continue;
            }
            let sum: f64 = cells.iter().map(|&(c, w)| w / get(c).v).sum();
            let h = 1.0 / sum;
            out.v += wy * h;
            for &(c, w) in cells {
                let p = get(c);
                out.grad(wy * h * h * w / (p.v * p.v), p);
            }
        }
    }

    /// Viscosities of the corner `at` of a flat z, from its own D_xy and the
    /// cells' normal rates, pressure and content interpolated to it.
    fn corner_viscosity(
        &self,
        x: At<'_>,
        cells: &[CellQ],
        at: (usize, usize, usize),
        out: &mut EdgeQ,
        frozen: &mut Option<f64>,
        recording: bool,
    ) {
        let cell = |c: Cell| &cells[self.cell_index(c)];
        let (mut dxx, mut dyy) = (Lin::<8>::cst(0.0), Lin::<8>::cst(0.0));
        let (mut p, mut phi) = (Lin::<16>::cst(0.0), Lin::<4>::cst(0.0));
        self.edge_interp(Pair::Xy, at, |c| cell(c).dxx[0], &mut dxx);
        self.edge_interp(Pair::Xy, at, |c| cell(c).dyy[0], &mut dyy);
        if self.flat_x || !self.harmonic_pressure {
            self.edge_interp(Pair::Xy, at, |c| cell(c).p, &mut p);
        } else {
            self.edge_pressure(Pair::Xy, at, |c| &cell(c).p, &mut p);
        }
        self.edge_interp(Pair::Xy, at, |c| self.cell_var(x, c, PHI), &mut phi);
        let mut strain = Lin::<24>::cst(0.0);
        self.strain_norm(&dxx, &dyy, &out.d[0], &mut strain);
        self.solid_viscosity(&strain, &p, frozen, recording, &mut out.visc[0]);
        self.fluid_viscosity(&phi, &strain, &p, &mut out.visc[1]);
    }

    /// Viscosities of the edge `at` of family `pair` on a 3-D grid: the
    /// strain-rate norm from its own D_ab, the other two shear components
    /// averaged from their families' edges ([`Discretisation::shear_at`])
    /// and the cells' normal rates interpolated to it.
    #[allow(clippy::too_many_arguments)]
    fn edge_viscosity(
        &self,
        x: At<'_>,
        cells: &[CellQ],
        edges: &[Vec<EdgeQ>; 3],
        pair: Pair,
        at: (usize, usize, usize),
        out: &mut EdgeQ,
        frozen: &mut Option<f64>,
        recording: bool,
    ) {
        let cell = |c: Cell| &cells[self.cell_index(c)];
        let mut normal = [Lin::<8>::cst(0.0); 3];
        self.edge_interp(pair, at, |c| cell(c).dxx[0], &mut normal[0]);
        self.edge_interp(pair, at, |c| cell(c).dyy[0], &mut normal[1]);
        self.edge_interp(pair, at, |c| cell(c).dzz[0], &mut normal[2]);
        let (mut p, mut phi) = (Lin::<16>::cst(0.0), Lin::<4>::cst(0.0));
        if !self.harmonic_pressure {
            self.edge_interp(pair, at, |c| cell(c).p, &mut p);
        } else {
            self.edge_pressure(pair, at, |c| &cell(c).p, &mut p);
        }
        self.edge_interp(pair, at, |c| self.cell_var(x, c, PHI), &mut phi);
        let place = Place::edge(pair, at);
        let mut shear = [Lin::<24>::cst(0.0); 3];
        for q in [Pair::Xy, Pair::Xz, Pair::Yz] {
            shear[q as usize] = if q == pair {
                Lin::comb(&[(1.0, &out.d[0])])
            } else {
                self.shear_at(&edges[q as usize], q, &place)
            };
        }
        let mut strain = Lin::<80>::cst(0.0);
        self.strain_norm_3d(
            [&normal[0], &normal[1], &normal[2]],
            [&shear[0], &shear[1], &shear[2]],
            &mut strain,
        );
        self.solid_viscosity(&strain, &p, frozen, recording, &mut out.visc[0]);
        self.fluid_viscosity(&phi, &strain, &p, &mut out.visc[1]);
    }

    /// ‖D^s‖ and the normal stresses of cell c into `q`, from the edges
    /// around it.
    fn cell_stress(
        &self,
        x: At<'_>,
        edges: &[Vec<EdgeQ>; 3],
        q: &mut CellQ,
        frozen: &mut Option<f64>,
        recording: bool,
        c: Cell,
    ) {
        let (i, j, k) = c;
        if self.flat_z {
            let corners = &edges[Pair::Xy as usize];
            let cs = [
                self.corner_index(i, j, k),
                self.corner_index(i + 1, j, k),
                self.corner_index(i, j + 1, k),
                self.corner_index(i + 1, j + 1, k),
            ];
            // In a flat x the left and right corners are the same ones.
            let (cs, w) = if self.flat_x {
                (&[cs[0], cs[2]][..], 0.25)
            } else {
                (&cs[..], 0.125)
            };
            // Four corners' da + db (4 + 2 each).
            let mut dxy = Lin::<24>::cst(0.0);
            for &e in cs {
                dxy.add(w, &corners[e].da[0]).add(w, &corners[e].db[0]);
            }
            self.strain_norm(&q.dxx[0], &q.dyy[0], &dxy, &mut q.strain);
        } else {
            let place = Place::cell(c);
            let shear = [Pair::Xy, Pair::Xz, Pair::Yz]
                .map(|p| self.shear_at(&edges[p as usize], p, &place));
            self.strain_norm_3d(
                [&q.dxx[0], &q.dyy[0], &q.dzz[0]],
                [&shear[0], &shear[1], &shear[2]],
                &mut q.strain,
            );
        }
        self.solid_viscosity(&q.strain, &q.p, frozen, recording, &mut q.visc[0]);
        let phi = self.cell_var(x, c, PHI);
        self.fluid_viscosity(&phi, &q.strain, &q.p, &mut q.visc[1]);
        for ph in 0..2 {
            if self.flat_z {
                for (n, k) in [strain::DEV_XX, strain::DEV_YY].into_iter().enumerate() {
                    q.dev[ph][n].set_comb(&[(k[0], &q.dxx[ph]), (k[1], &q.dyy[ph])]);
                }
            } else {
                for (n, k) in strain::DEV_3D.into_iter().enumerate() {
                    q.dev[ph][n].set_comb(&[
                        (k[0], &q.dxx[ph]),
                        (k[1], &q.dyy[ph]),
                        (k[2], &q.dzz[ph]),
                    ]);
                }
            }
        }
    }
    /// Face geometry of x-face f in row j, layer k.
    #[inline]
    fn x_face<const D3: bool>(&self, f: usize, j: usize, k: usize) -> Face {
        let (lo, hi) = self.grid.x.neighbours(f);
        let (lo, hi) = (lo.expect("interior face"), hi.expect("interior face"));
        let y = Tangent {
            dir: Dir::Y,
            width: self.grid.y.width(j),
            pair: Pair::Xy,
            edges: [self.corner_index(f, j, k), self.corner_index(f, j + 1, k)],
            normal_first: true,
        };
        let z = D3.then(|| Tangent {
            dir: Dir::Z,
            width: self.grid.z.width(k),
            pair: Pair::Xz,
            edges: [
                self.edge_index(Pair::Xz, f, k, j),
                self.edge_index(Pair::Xz, f, k + 1, j),
            ],
            normal_first: true,
        });
        Face {
            dir: Dir::X,
            slot: self.layout.idx_at((f % self.grid.nx(), j, k), US),
            lo: (lo, j, k),
            hi: (hi, j, k),
            h: self.grid.x.centre_distance(f),
            w_lo: self.grid.x.width(lo),
            w_hi: self.grid.x.width(hi),
            tangents: [Some(y), z],
        }
    }

    /// Face geometry of y-face g in column i, layer k.
    #[inline]
    fn y_face<const D3: bool>(&self, i: usize, g: usize, k: usize) -> Face {
        let x = Tangent {
            dir: Dir::X,
            width: self.grid.x.width(i),
            pair: Pair::Xy,
            edges: [self.corner_index(i, g, k), self.corner_index(i + 1, g, k)],
            normal_first: false,
        };
        let z = D3.then(|| Tangent {
            dir: Dir::Z,
            width: self.grid.z.width(k),
            pair: Pair::Yz,
            edges: [
                self.edge_index(Pair::Yz, g, k, i),
                self.edge_index(Pair::Yz, g, k + 1, i),
            ],
            normal_first: true,
        });
        Face {
            dir: Dir::Y,
            slot: self.layout.idx_at((i, g - 1, k), VS),
            lo: (i, g - 1, k),
            hi: (i, g, k),
            h: self.grid.y.centre_distance(g),
            w_lo: self.grid.y.width(g - 1),
            w_hi: self.grid.y.width(g),
            tangents: [Some(x), z],
        }
    }

    /// Face geometry of z-face e in column i, row j (a 3-D grid).
    #[inline]
    fn z_face(&self, i: usize, j: usize, e: usize) -> Face {
        let (lo, hi) = self.grid.z.neighbours(e);
        let (lo, hi) = (lo.expect("interior face"), hi.expect("interior face"));
        let x = Tangent {
            dir: Dir::X,
            width: self.grid.x.width(i),
            pair: Pair::Xz,
            edges: [
                self.edge_index(Pair::Xz, i, e, j),
                self.edge_index(Pair::Xz, i + 1, e, j),
            ],
            normal_first: false,
        };
        let y = Tangent {
            dir: Dir::Y,
            width: self.grid.y.width(j),
            pair: Pair::Yz,
            edges: [
                self.edge_index(Pair::Yz, j, e, i),
                self.edge_index(Pair::Yz, j + 1, e, i),
            ],
            normal_first: false,
        };
        Face {
            dir: Dir::Z,
            slot: self.layout.idx_at((i, j, e % self.grid.nz()), WS),
            lo: (i, j, lo),
            hi: (i, j, hi),
            h: self.grid.z.centre_distance(e),
            w_lo: self.grid.z.width(lo),
            w_hi: self.grid.z.width(hi),
            tangents: [Some(x), Some(y)],
        }
    }

    /// Gravity along `dir` (none along z).
    fn gravity_along(&self, dir: Dir) -> f64 {
        match dir {
            Dir::X => self.gravity[0],
            Dir::Y => self.gravity[1],
            Dir::Z => 0.0,
        }
    }

    /// Content of a face control volume that weighs on the face, φ^w.
    #[inline]
    fn weight_content(&self, x: At<'_>, face: &Face) -> Lin<4> {
        let g = self.gravity_along(face.dir);
        let phi = |c: Option<Cell>| match c {
            Some(c) => self.cell_var(x, c, PHI),
            None => Lin::<1>::cst(0.0),
        };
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

    /// Velocity of `phase` along the tangent `t` averaged onto a face: the
    /// four t-faces of the cells either side of it.
    #[inline]
    fn tangential_velocity(&self, x: At<'_>, face: &Face, t: &Tangent, phase: usize) -> Lin<4> {
        let mut out = Lin::cst(0.0);
        let (i, j, k) = face.lo;
        match (face.dir, t.dir) {
            (Dir::X, Dir::Y) => {
                // v on the y-faces j, j+1 of the cells left and right of
                // the x-face; in a flat x they are the one cell.
                let (cs, w) = if self.flat_x {
                    (&[i][..], 0.5)
                } else {
                    (&[i, face.hi.0][..], 0.25)
                };
                for &c in cs {
                    for g in [j, j + 1] {
                        out.add(w, &self.v(x, c, g, k, phase));
                    }
                }
            }
            (Dir::Y, Dir::X) => {
                for row in [j, face.hi.1] {
                    for f in [i, i + 1] {
                        out.add(0.25, &self.u(x, f, row, k, phase));
                    }
                }
            }
            _ => self.tangential_velocity_3d(x, face, t, phase, &mut out),
        }
        out
    }

    /// [`Discretisation::tangential_velocity`] along z, and on z-faces.
    fn tangential_velocity_3d(
        &self,
        x: At<'_>,
        face: &Face,
        t: &Tangent,
        phase: usize,
        out: &mut Lin<4>,
    ) {
        let one = face.dir == Dir::X && self.flat_x;
        let w = if one { 0.5 } else { 0.25 };
        for (n, &(i, j, k)) in [face.lo, face.hi].iter().enumerate() {
            if n == 1 && one {
                break;
            }
            let (a, b) = match t.dir {
                Dir::X => (self.u(x, i, j, k, phase), self.u(x, i + 1, j, k, phase)),
                Dir::Y => (self.v(x, i, j, k, phase), self.v(x, i, j + 1, k, phase)),
                Dir::Z => (self.w(x, i, j, k, phase), self.w(x, i, j, k + 1, phase)),
            };
            out.add(w, &a).add(w, &b);
        }
    }

    /// Emits the two momentum residuals of one face; `D3`: the grid is 3-D
    /// (the face has a second tangential axis).
    fn momentum<S: Sink, const D3: bool>(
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
        let n_axis = face.dir as usize;
        let g_n = self.gravity_along(face.dir);
        let lo = &ws.cells[self.cell_index(face.lo)];
        let hi = &ws.cells[self.cell_index(face.hi)];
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
        // advection), per tangential axis.
        let first = face.tangents[0].expect("a face has a tangential axis");
        let along = |t: &Tangent| {
            [
                self.tangential_velocity(x, face, t, 0),
                self.tangential_velocity(x, face, t, 1),
            ]
        };
        let tv_first = along(&first);
        // The second tangential axis of a 3-D grid.
        let second = if D3 {
            face.tangents[1].map(|t| (t, along(&t)))
        } else {
            None
        };
        let mut slip_sq = slip_n.v * slip_n.v;
        let slip_t = tv_first[1].v - tv_first[0].v;
        slip_sq += slip_t * slip_t;
        if let Some((_, tv)) = &second {
            let slip_t = tv[1].v - tv[0].v;
            slip_sq += slip_t * slip_t;
        }
        let slip = slip_sq.sqrt();
        let drag = c.drag(phi_c.v, slip);
        // φ^c (2), the normal slip (2) and two tangential slips (2 × 8).
        let mut beta = Lin::<20>::cst(drag.value + self.beta_floor);
        beta.grad(drag.d_phi, &phi_c);
        if slip > 0.0 {
            let k = drag.d_slip / slip;
            beta.grad(k * slip_n.v, &slip_n);
            let mut tangential = |tv: &[Lin<4>; 2]| {
                let slip_t = tv[1].v - tv[0].v;
                beta.grad(k * slip_t, &tv[1]).grad(-k * slip_t, &tv[0]);
            };
            tangential(&tv_first);
            if let Some((_, tv)) = &second {
                tangential(tv);
            }
        }
        let dp: Lin<2> = Lin::comb(&[
            (1.0 / face.h, &self.cell_var(x, face.hi, P)),
            (-1.0 / face.h, &self.cell_var(x, face.lo, P)),
        ]);
        let dpp: Lin<8> = Lin::comb(&[(1.0 / face.h, &hi.p), (-1.0 / face.h, &lo.p)]);
        // The phase fractions of the face volume. A round-off negative φ
        // (|φ| ≤ 1e-6 is accepted in empty cells) counts as zero: with
        // φ < 0 the solid inertia c0 ρs φ is negative and outweighs the drag
        // floor at small steps, and the ghost solid velocity runs away
        // (seen: |u^s| ~ 1e6 m/s above a bed settled at tol 1e-3).
        let phi_m = if phi_c.v < 0.0 { Lin::cst(0.0) } else { phi_c };
        // In a flat x, an x-face's cells are one cell (its normal stresses
        // cancel, ∂u/∂x = 0) and the edges either side of a face along x
        // are one edge (its shear stresses cancel, ∂u_n/∂x = 0).
        let flat_normal = self.flat_x && face.dir == Dir::X;
        let flat = |t: &Tangent| self.flat_x && t.dir == Dir::X;
        let mut accel = Lin::<32>::cst(0.0);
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
            accel.reset(bdf.hist[row]).add(bdf.c0, u);
            let dn = match face.dir {
                Dir::X => Lin::<4>::comb(&[(0.5, &lo.dxx[phase]), (0.5, &hi.dxx[phase])]),
                Dir::Y => Lin::<4>::comb(&[(0.5, &lo.dyy[phase]), (0.5, &hi.dyy[phase])]),
                Dir::Z => Lin::<4>::comb(&[(0.5, &lo.dzz[phase]), (0.5, &hi.dzz[phase])]),
            };
            if !flat_normal {
                accel.add_product(1.0, u, &dn);
            }
            // u_t ∂_t u_n, ∂_t u_n from the edges either side along t.
            let mut advect = |t: &Tangent, tv: &[Lin<4>; 2]| {
                let edges = &ws.edges[t.pair as usize];
                let rate = |e: usize| {
                    if t.normal_first {
                        &edges[e].da[phase]
                    } else {
                        &edges[e].db[phase]
                    }
                };
                let dt: Lin<8> = Lin::comb(&[(0.5, rate(t.edges[0])), (0.5, rate(t.edges[1]))]);
                accel.add_product(1.0, &tv[phase], &dt);
            };
            if !flat(&first) {
                advect(&first, &tv_first);
            }
            if let Some((t, tv)) = &second
                && !flat(t)
            {
                advect(t, tv);
            }
            emit_product(r, sink, row, rho, &fraction, &accel);
            // Pore pressure gradient, (φ or 1-φ) ∂_n p.
            emit_product(r, sink, row, 1.0, &fraction, &dp);
            // Stress divergence: τ = 2 visc dev(D) at cells, 2 visc D_nt on
            // edges. The cells (normal stress) or edges (shear stresses) on
            // either side, with their coefficients.
            if !flat_normal {
                for (cell, a) in [(hi, -2.0), (lo, 2.0)] {
                    let (visc, dev) = (&cell.visc[phase], &cell.dev[phase][n_axis]);
                    emit_product(r, sink, row, a / face.h, visc, dev);
                }
            }
            let mut shear = |t: &Tangent| {
                let edges = &ws.edges[t.pair as usize];
                for (e, a) in [(t.edges[1], -2.0), (t.edges[0], 2.0)] {
                    let (visc, d) = (&edges[e].visc[phase], &edges[e].d[phase]);
                    emit_product(r, sink, row, a / t.width, visc, d);
                }
            };
            if !flat(&first) {
                shear(&first);
            }
            if let Some((t, _)) = &second
                && !flat(t)
            {
                shear(t);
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
        smoothed_upwind(v, self.upwind_width)
    }

    /// The smoothed upwind donor of the contents `lo`, `hi` of a face's two
    /// cells (their own, or reconstructed on the face), at the face
    /// velocity `v`: w lo + (1-w) hi, less 2 w (1-w)
    /// |lo - hi|. The plain blend gives the downstream cell's content to the
    /// flux and drains an empty cell next to a full one where |v| ~ U_w;
    /// with the correction the flux out of a cell never exceeds |v| times
    /// its own content, and at v = 0 the donor is the emptier cell
    /// (docs/NUMERICS.md §6 item 4). |Δ| is smoothed at Δ = 0 on DONOR_EPS.
    fn donor<const A: usize, const B: usize>(
        &self,
        lo: &Lin<A>,
        hi: &Lin<A>,
        v: &Lin<1>,
        width: f64,
    ) -> Lin<B> {
        let (w, dw) = smoothed_upwind(v.v, width);
        let diff = lo.v - hi.v;
        let root = (diff * diff + DONOR_EPS * DONOR_EPS).sqrt();
        let abs = root - DONOR_EPS;
        let d_abs = diff / root;
        let c = 2.0 * w * (1.0 - w);
        let dc = 2.0 * dw * (1.0 - 2.0 * w);
        let mut d = Lin::<B>::cst(w * lo.v + (1.0 - w) * hi.v - c * abs);
        d.grad(w - c * d_abs, lo)
            .grad(1.0 - w + c * d_abs, hi)
            .grad(dw * diff - dc * abs, v);
        d
    }

    /// Width along `dir` of cell `c`.
    fn width_along(&self, dir: Dir, (i, j, k): Cell) -> f64 {
        match dir {
            Dir::X => self.grid.x.width(i),
            Dir::Y => self.grid.y.width(j),
            Dir::Z => self.grid.z.width(k),
        }
    }

    /// The solid fraction of cell `c` reconstructed on its face towards
    /// the face's other cell `d`, which lies `step` (±1) from it along the
    /// bed axis `dir`: φ_c + ½ L(a, b) ([`limited_change`]), with a and b
    /// the changes from the cell beyond c (upstream of the face) to c and
    /// from c to d, each scaled to one width of c. At a wall (no cell
    /// beyond c) it is φ_c: first order there.
    fn reconstructed(&self, x: At<'_>, dir: Dir, c: Cell, d: Cell, step: isize) -> Lin<4> {
        let own = self.cell_var(x, c, PHI);
        let mut q = Lin::<4>::cst(own.v);
        let Some(u) = self.beyond(dir, c, -step) else {
            q.grad(1.0, &own);
            return q;
        };
        let (up, down) = (self.cell_var(x, u, PHI), self.cell_var(x, d, PHI));
        let wc = self.width_along(dir, c);
        let sa = 2.0 * wc / (wc + self.width_along(dir, u));
        let sb = 2.0 * wc / (wc + self.width_along(dir, d));
        let (l, da, db) = limited_change((own.v - up.v) * sa, (down.v - own.v) * sb);
        q.v += 0.5 * l;
        q.grad(1.0 + 0.5 * (da * sa - db * sb), &own)
            .grad(-0.5 * da * sa, &up)
            .grad(0.5 * db * sb, &down);
        q
    }

    /// The solid and fluid volume fluxes through a face of area `area` (per
    /// unit span). Each phase's content is upwinded on that phase's own
    /// velocity, so that each flux is continuous where its velocity changes
    /// sign. (The fluid's content upwinded on the solid velocity would jump
    /// by Δφ u^f where u^s crosses zero with the fluid seeping through,
    /// and make the mixture's constraint fold there: docs/NUMERICS.md §2.)
    /// The fluid's switch is the wider one (`solver.fluid_upwind_width`,
    /// U_f): where it switches, |u^f| ≲ U_f, the donor only shares a flux
    /// of that size between the two contents. On faces along the bed with
    /// `along_bed_order` 2 the donor blends the two cells' reconstructed
    /// contents on the face ([`Discretisation::reconstructed`]), else the
    /// cells' own. Each flux then holds up to 8 partials (4 with the cells'
    /// own contents), so the mixture flux of [`Discretisation::face_fluxes`]
    /// needs `N` = 16 on those faces.
    fn fluxes<const N: usize>(&self, x: At<'_>, face: &Face, area: f64) -> (Lin<N>, Lin<N>) {
        let us = self.unknown(x, face.slot);
        let uf = self.unknown(x, face.slot + 1);
        if face.dir != Dir::Y && self.along_bed_order == 2 {
            let lo = self.reconstructed(x, face.dir, face.lo, face.hi, 1);
            let hi = self.reconstructed(x, face.dir, face.hi, face.lo, -1);
            self.carried::<4, 8, N>(&lo, &hi, &us, &uf, area)
        } else {
            let lo = self.cell_var(x, face.lo, PHI);
            let hi = self.cell_var(x, face.hi, PHI);
            self.carried::<1, 4, N>(&lo, &hi, &us, &uf, area)
        }
    }

    /// The solid and fluid fluxes through a face of area `area` whose two
    /// cells offer the solid contents `lo`, `hi` (capacity `A`): each
    /// phase's donor on its own velocity (capacity `C`), times it.
    fn carried<const A: usize, const C: usize, const N: usize>(
        &self,
        lo: &Lin<A>,
        hi: &Lin<A>,
        us: &Lin<1>,
        uf: &Lin<1>,
        area: f64,
    ) -> (Lin<N>, Lin<N>) {
        let fluid = |phi: &Lin<A>| {
            let mut f = Lin::<A>::cst(1.0);
            f.add(-1.0, phi);
            f
        };
        let phi: Lin<C> = self.donor(lo, hi, us, self.upwind_width);
        let fluid_content: Lin<C> = self.donor(&fluid(lo), &fluid(hi), uf, self.fluid_upwind_width);
        let (mut fs, mut ff) = (Lin::cst(0.0), Lin::cst(0.0));
        fs.add_product(area, &phi, us);
        ff.add_product(area, &fluid_content, uf);
        (fs, ff)
    }

    /// The solid and fluid volume fluxes per unit area [m/s] through x-face
    /// `f` (the left face of column f) in row j, layer k of state `x`, as
    /// the mass and mixture equations carry them (positive down the slope).
    /// `f` must be an interior face (it panics on a wall face); on a single
    /// periodic column the equations carry no x-flux, whatever this gives.
    pub fn x_face_fluxes(&self, x: &[f64], f: usize, j: usize, k: usize) -> (f64, f64) {
        let face = self.x_face::<false>(f, j, k);
        let at = At {
            x,
            values_only: true,
        };
        let (fs, ff) = self.fluxes::<16>(at, &face, 1.0);
        (fs.v, ff.v)
    }

    /// Emits the mass and mixture contributions of one face to its cells.
    fn face_fluxes<S: Sink, const N: usize>(
        &self,
        x: At<'_>,
        face: &Face,
        area: f64,
        r: &mut [f64],
        sink: &mut S,
    ) {
        let (fs, ff) = self.fluxes::<N>(x, face, area);
        let mut mix = fs;
        mix.add(1.0, &ff);
        for (cell, sign) in [(face.lo, 1.0), (face.hi, -1.0)] {
            let (i, j, k) = cell;
            let vol = self.grid.volume_at(i, j, k);
            emit(r, sink, self.layout.idx_at(cell, PHI), sign / vol, &fs);
            if cell != self.p_ref_cell {
                emit(r, sink, self.layout.idx_at(cell, P), sign / vol, &mix);
            }
        }
    }

    /// Upwind advection u^s·∇q of φ_pl and p_ss at cell c, into `out`.
    fn advection(&self, x: At<'_>, c: Cell, out: &mut [Lin<32>; 2]) {
        for o in out.iter_mut() {
            o.reset(0.0);
        }
        // In a flat x, q has no x-gradient; on a flat z none along z.
        let dirs = match (self.flat_x, self.flat_z) {
            (true, true) => &[Dir::Y][..],
            (false, true) => &[Dir::X, Dir::Y][..],
            (true, false) => &[Dir::Y, Dir::Z][..],
            (false, false) => &DIRS[..],
        };
        for &dir in dirs {
            let (i, j, k) = c;
            let (u_lo, u_hi, h_lo, h_hi) = match dir {
                Dir::X => (
                    self.u(x, i, j, k, 0),
                    self.u(x, i + 1, j, k, 0),
                    self.grid.x.centre_distance(i),
                    self.grid.x.centre_distance(i + 1),
                ),
                Dir::Y => (
                    self.v(x, i, j, k, 0),
                    self.v(x, i, j + 1, k, 0),
                    self.grid.y.centre_distance(j),
                    self.grid.y.centre_distance(j + 1),
                ),
                Dir::Z => (
                    self.w(x, i, j, k, 0),
                    self.w(x, i, j, k + 1, 0),
                    self.grid.z.centre_distance(k),
                    self.grid.z.centre_distance(k + 1),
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
    /// from the cell and edge quantities of `ws`.
    fn add_terms<S: Sink>(
        &self,
        x: At<'_>,
        bdf: &Bdf,
        ws: &Workspace,
        r: &mut [f64],
        sink: &mut S,
        rows: Range<usize>,
    ) {
        if self.flat_z {
            self.add_terms_of::<S, false>(x, bdf, ws, r, sink, rows);
        } else {
            self.add_terms_of::<S, true>(x, bdf, ws, r, sink, rows);
        }
    }

    /// [`Discretisation::add_terms`] on a flat z (`D3` false) or a 3-D grid.
    fn add_terms_of<S: Sink, const D3: bool>(
        &self,
        x: At<'_>,
        bdf: &Bdf,
        ws: &Workspace,
        r: &mut [f64],
        sink: &mut S,
        rows: Range<usize>,
    ) {
        let (nx, ny, nz) = (self.grid.nx(), self.grid.ny(), self.grid.nz());
        let (gx, gy, gz) = (&self.grid.x, &self.grid.y, &self.grid.z);
        let c = &self.closures;
        // Faces: momentum, and fluxes into the cells.
        for j in rows.clone() {
            for k in 0..nz {
                for f in 0..self.cx() {
                    if gx.is_wall(f) {
                        continue;
                    }
                    let face = self.x_face::<D3>(f, j, k);
                    self.momentum::<S, D3>(x, bdf, ws, &face, r, sink);
                    // In a flat x the flux leaves and enters the same cell.
                    if !self.flat_x {
                        let area = gy.width(j) * gz.width(k);
                        self.face_fluxes::<S, 16>(x, &face, area, r, sink);
                    }
                }
            }
        }
        // Face g is the top face of cell g-1 (its y-momentum row) and
        // carries the fluxes between cells g-1 and g.
        for g in rows.start.max(1)..(rows.end + 1).min(ny) {
            for k in 0..nz {
                for i in 0..nx {
                    let face = self.y_face::<D3>(i, g, k);
                    self.momentum::<S, D3>(x, bdf, ws, &face, r, sink);
                    let area = gx.width(i) * gz.width(k);
                    self.face_fluxes::<S, 8>(x, &face, area, r, sink);
                }
            }
        }
        if D3 {
            for j in rows.clone() {
                for e in 0..self.cz() {
                    if gz.is_wall(e) {
                        continue;
                    }
                    for i in 0..nx {
                        let face = self.z_face(i, j, e);
                        self.momentum::<S, D3>(x, bdf, ws, &face, r, sink);
                        let area = gx.width(i) * gy.width(j);
                        self.face_fluxes::<S, 16>(x, &face, area, r, sink);
                    }
                }
            }
        }
        // Cells: time derivatives, sources, advection, dummies, datum.
        // Scratch quantities, rebuilt in place per cell.
        let mut adv = [Lin::<32>::cst(0.0); 2];
        let mut src = Lin::<80>::cst(0.0);
        let l = &self.layout;
        for j in rows {
            for col in 0..l.columns() {
                let cell = self.cell_of(col, j);
                let q = &ws.cells[self.cell_index(cell)];
                for var in [PHI, PHI_PL, P_SS] {
                    let k = l.idx(col, j, var);
                    r[k] += bdf.c0 * x[k] + bdf.hist[k];
                    sink.add(k, k as u32, bdf.c0);
                }
                let phi = self.cell_var(x, cell, PHI);
                let phi_pl = self.cell_var(x, cell, PHI_PL);
                let p_ss = self.cell_var(x, cell, P_SS);
                self.advection(x, cell, &mut adv);
                emit(r, sink, l.idx(col, j, PHI_PL), 1.0, &adv[0]);
                emit(r, sink, l.idx(col, j, P_SS), 1.0, &adv[1]);
                if self.dilatancy {
                    let s = c.plastic_source(phi.v, phi_pl.v, q.strain.v, q.p.v);
                    src.reset(s.value)
                        .grad(s.d_phi, &phi)
                        .grad(s.d_phi_pl, &phi_pl)
                        .grad(s.d_strain, &q.strain)
                        .grad(s.d_p, &q.p);
                    emit(r, sink, l.idx(col, j, PHI_PL), -1.0, &src);
                }
                let s = c.shear_pressure_source(phi.v, q.strain.v, p_ss.v);
                src.reset(s.value)
                    .grad(s.d_phi, &phi)
                    .grad(s.d_strain, &q.strain)
                    .grad(s.d_p_ss, &p_ss);
                emit(r, sink, l.idx(col, j, P_SS), -1.0, &src);
                // Dry cells: no grains, no shear-induced pressure.
                if phi.v < self.dry_phi {
                    let (dry_phi, dry_time) = (self.dry_phi, self.dry_time);
                    let gap = 1.0 - phi.v / dry_phi;
                    let k = l.idx(col, j, P_SS);
                    r[k] += p_ss.v * gap * gap / dry_time;
                    sink.add(k, k as u32, gap * gap / dry_time);
                    let dphi = -2.0 * p_ss.v * gap / (dry_phi * dry_time);
                    sink.add(k, l.idx(col, j, PHI) as u32, dphi);
                }
                if self.dilute_phi > 0.0 {
                    let (s_phi, dry_time) = (self.dilute_phi, self.dry_time);
                    let w = (-phi.v.max(0.0) / s_phi).exp();
                    let k = l.idx(col, j, P_SS);
                    r[k] += p_ss.v * w / dry_time;
                    sink.add(k, k as u32, w / dry_time);
                    if phi.v > 0.0 {
                        let dphi = -p_ss.v * w / (s_phi * dry_time);
                        sink.add(k, l.idx(col, j, PHI) as u32, dphi);
                    }
                }
                if cell == self.p_ref_cell {
                    let k = l.idx(col, j, P);
                    r[k] += x[k];
                    sink.add(k, k as u32, 1.0);
                }
                for &var in l.velocity_slots() {
                    if l.is_dummy(col, j, var) {
                        let k = l.idx(col, j, var);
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

/// The axes, in [`Dir`] order.
const DIRS: [Dir; 3] = [Dir::X, Dir::Y, Dir::Z];

/// A place on the grid: per axis an index, and whether it counts faces
/// (else cells).
struct Place {
    pos: [usize; 3],
    face: [bool; 3],
}

impl Place {
    fn cell((i, j, k): Cell) -> Place {
        Place {
            pos: [i, j, k],
            face: [false; 3],
        }
    }

    /// The edge (fa, fb, n) of family `pair`.
    fn edge(pair: Pair, (fa, fb, n): (usize, usize, usize)) -> Place {
        let (a, b) = pair.axes();
        let mut place = Place {
            pos: [n; 3],
            face: [false; 3],
        };
        place.pos[a as usize] = fa;
        place.pos[b as usize] = fb;
        place.face[a as usize] = true;
        place.face[b as usize] = true;
        place
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::layout::UF;

    /// The discretisation of `grid` under gravity along -y, φ_pl frozen.
    fn untilted(grid: Grid) -> Discretisation {
        Discretisation::new(
            grid,
            Closures::montella2021(),
            [0.0, -9.81],
            false,
            &Numerics::default(),
        )
    }

    /// A column of four cells (φ_pl frozen) and the y-face between its
    /// cells 1 and 2.
    fn four_cells() -> (Discretisation, Face) {
        let grid = Grid::column(4, 4e-3, 1.0, 3e-4);
        let d = untilted(grid);
        let face = d.y_face::<false>(0, 2, 0);
        (d, face)
    }

    /// The scale of the solid's shear rate across a bed surface
    /// (docs/NUMERICS.md §2): the larger of the two columns' ratios
    /// (2 φ_hi + ε)/φ_lo where both are below 1, with its gradient; 1 inside
    /// a bed, on a scarp, in clear fluid and at a y-wall; the same on the
    /// (y, z) edges of a 3-D grid.
    #[test]
    fn the_shear_rate_scale_acts_only_on_top_of_a_bed() {
        let grid = Grid::solid(
            Axis::uniform(3, 3e-3, false),
            Axis::uniform(5, 5e-3, false),
            Axis::uniform(2, 2e-3, false),
        );
        let d = untilted(grid);
        let l = d.layout;
        let mut x = vec![0.0; d.len()];
        // Column by column (the same along z): a bed in rows 0-1, the
        // row above it dilute in columns 0 and 1 and half full in column
        // 2, then clear fluid (round-off contents).
        let top = [1e-3, 2e-3, 0.4];
        for i in 0..3 {
            for k in 0..2 {
                let rows = [0.58, 0.5, top[i], -1e-9, 1e-9];
                for (j, phi) in rows.into_iter().enumerate() {
                    x[l.idx_at((i, j, k), PHI)] = phi;
                }
            }
        }
        let at = At {
            x: &x,
            values_only: false,
        };
        let phi = |i, j| l.idx_at((i, j, 0), PHI) as u32;
        // On the surface between columns 0 and 1: column 1's ratio, the larger.
        let s = d.surface_scale(at, Pair::Xy, 2, 1, 0).expect("a surface");
        let r = (2.0 * 2e-3 + SURFACE_EPS) / 0.5;
        assert_eq!(s.v, r);
        let grad: Vec<_> = s.terms().collect();
        assert_eq!(grad, vec![(phi(1, 2), 2.0 / 0.5), (phi(1, 1), -r / 0.5)]);
        // At the x-wall, the one column.
        let s = d.surface_scale(at, Pair::Xy, 2, 0, 0).expect("a surface");
        assert_eq!(s.v, (2.0 * 1e-3 + SURFACE_EPS) / 0.5);
        // Column 2 is more than half as full as the bed below: a scarp.
        assert!(d.surface_scale(at, Pair::Xy, 2, 2, 0).is_none());
        // Inside the bed, in clear fluid, at the floor.
        for fy in [1, 4, 0] {
            assert!(d.surface_scale(at, Pair::Xy, fy, 1, 0).is_none(), "{fy}");
        }
        // A (y, z) edge on the surface, in column 0: both z-cells alike.
        let s = d.surface_scale(at, Pair::Yz, 2, 1, 0).expect("a surface");
        assert_eq!(s.v, (2.0 * 1e-3 + SURFACE_EPS) / 0.5);
        // Over the dilute row the clear fluid's round-off negative content
        // counts as zero: ε over the dilute content, column 0's the larger.
        let s = d
            .surface_scale(at, Pair::Xy, 3, 1, 0)
            .expect("over a dilute row");
        assert_eq!(s.v, SURFACE_EPS / 1e-3);
        // The corner's rates: the solid's ∂u_x/∂y scaled, ∂u_y/∂x and the
        // fluid's as they are, D_xy their mean.
        let mut x = x.clone();
        for i in 1..3 {
            for (j, u) in [(1, 1e-5), (2, 4e-5)] {
                x[l.idx_at((i, j, 0), US)] = u;
                x[l.idx_at((i, j, 0), UF)] = u;
            }
            x[l.idx_at((i, 1, 0), VS)] = 3e-6 * i as f64;
        }
        let at = At {
            x: &x,
            values_only: false,
        };
        let mut q = Workspace::new(&d.grid).edges[0][0];
        d.edge_rates(at, Pair::Xy, (1, 2, 0), &mut q);
        let h = d.grid.y.centre_distance(2);
        let raw = (4e-5 - 1e-5) / h;
        assert!((q.da[1].v - raw).abs() <= 1e-12 * raw);
        assert!((q.da[0].v - r * raw).abs() <= 1e-12 * raw);
        for ph in 0..2 {
            assert_eq!(q.d[ph].v, 0.5 * q.da[ph].v + 0.5 * q.db[ph].v);
        }
        let ha = d.grid.x.centre_distance(1);
        assert!((q.db[0].v - 3e-6 / ha).abs() <= 1e-12 * q.db[0].v);
        assert_eq!(q.db[1].v, 0.0);
    }

    /// The donor never drains an empty cell: for every face velocity, the
    /// flux out of a cell is at most |u| times that cell's content.
    #[test]
    fn the_smoothed_donor_never_drains_an_empty_cell() {
        let (d, face) = four_cells();
        let l = d.layout;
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
                let (fs, _) = d.fluxes::<8>(at, &face, 1.0);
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

    /// Each phase is upwinded on its own velocity: where the solid velocity
    /// at a bed surface changes sign with the fluid seeping up through it
    /// (the top of the loose box's pile: φ 0.57 below, 0.35 above, u^f
    /// 1.1e-5 m/s), the mixture flux changes by no more than the solid
    /// flux's |Δu^s| φ. Upwinded on u^s, the fluid's content would make it
    /// jump by (φ_lo - φ_hi) u^f = 2.4e-6 m/s within ±U_w, and the mixture's
    /// constraint fold there. The same holds for the fluid's own switch.
    #[test]
    fn each_flux_is_continuous_where_its_velocity_changes_sign() {
        let (d, face) = four_cells();
        let l = d.layout;
        let (lo, hi) = (0.57, 0.35);
        let fluxes = |us: f64, uf: f64| {
            let mut x = vec![0.0; l.len()];
            x[l.idx(0, 1, PHI)] = lo;
            x[l.idx(0, 2, PHI)] = hi;
            x[face.slot] = us;
            x[face.slot + 1] = uf;
            let at = At {
                x: &x,
                values_only: false,
            };
            let (fs, ff) = d.fluxes::<8>(at, &face, 1.0);
            (fs.v, ff.v)
        };
        // u^s across ±10 U_w of the solid's switch.
        let du = 10.0 * d.upwind_width;
        let (s0, f0) = fluxes(-du, 1.1e-5);
        let (s1, f1) = fluxes(du, 1.1e-5);
        let change = (s1 + f1) - (s0 + f0);
        assert!(
            change.abs() <= 2.0 * du * lo * (1.0 + 1e-9),
            "the mixture flux jumps by {change:e} as u^s crosses zero"
        );
        assert_eq!(f0, f1, "the fluid flux depends on u^s");
        // u^f across ±10 U_f of the fluid's switch.
        let du = 10.0 * d.fluid_upwind_width;
        let (s0, f0) = fluxes(1.1e-5, -du);
        let (s1, f1) = fluxes(1.1e-5, du);
        assert_eq!(s0, s1, "the solid flux depends on u^f");
        assert!(
            (f1 - f0).abs() <= 2.0 * du * (1.0 - hi) * (1.0 + 1e-9),
            "the fluid flux jumps by {:e} as u^f crosses zero",
            f1 - f0
        );
    }

    /// The coordinates of `place` on `grid`: faces or centres per axis.
    fn position(d: &Discretisation, place: &Place) -> [f64; 3] {
        DIRS.map(|dir| {
            let (at, face) = (place.pos[dir as usize], place.face[dir as usize]);
            let axis = d.axis(dir);
            if face { axis.face(at) } else { axis.centre(at) }
        })
    }

    /// Every edge (fa, fb, n) of family `pair` on `d`'s grid.
    fn edges_of(d: &Discretisation, pair: Pair) -> Vec<(usize, usize, usize)> {
        let (a, b) = pair.axes();
        let third = DIRS.into_iter().find(|&t| t != a && t != b).unwrap();
        let mut out = Vec::new();
        for fa in 0..d.axis(a).face_count() {
            for fb in 0..d.axis(b).face_count() {
                for n in 0..d.axis(third).n() {
                    out.push((fa, fb, n));
                }
            }
        }
        out
    }

    /// A linear field set on the edges of one family is averaged by
    /// `shear_at` onto the cells and the other families' edges exactly
    /// (but at walls, where a family in cells is taken from the adjacent
    /// cell), and a linear cell field is interpolated by `edge_interp` onto
    /// every interior edge of every family exactly: the weights and the
    /// index maps of the 3-D edges.
    #[test]
    fn edge_averages_are_exact_for_linear_fields() {
        let grid = Grid::solid(
            Axis::uniform(4, 4e-3, false),
            Axis::uniform(5, 5e-3, false),
            Axis::uniform(3, 3e-3, false),
        );
        let d = untilted(grid);
        let f = |p: [f64; 3]| 1.0 + 200.0 * p[0] + 300.0 * p[1] + 500.0 * p[2];
        let pairs = [Pair::Xy, Pair::Xz, Pair::Yz];
        let mut ws = Workspace::new(&d.grid);
        for q in pairs {
            for at in edges_of(&d, q) {
                let e = d.edge_index(q, at.0, at.1, at.2);
                ws.edges[q as usize][e].d[0] = Lin::cst(f(position(&d, &Place::edge(q, at))));
            }
        }
        // A place is interior if none of its faces is a wall.
        let interior = |p: &Place| {
            DIRS.into_iter()
                .all(|t| !p.face[t as usize] || !d.axis(t).is_wall(p.pos[t as usize]))
        };
        let mut places = Vec::new();
        for i in 0..d.grid.nx() {
            for j in 0..d.grid.ny() {
                for k in 0..d.grid.nz() {
                    places.push(Place::cell((i, j, k)));
                }
            }
        }
        for p in pairs {
            for at in edges_of(&d, p) {
                places.push(Place::edge(p, at));
            }
        }
        let mut checked = 0;
        for place in places.iter().filter(|p| interior(p)) {
            for q in pairs {
                // An edge of q itself is not averaged (it is its own value).
                let own = DIRS.into_iter().all(|t| {
                    let (a, b) = q.axes();
                    place.face[t as usize] == (t == a || t == b)
                });
                if own {
                    continue;
                }
                let got = d.shear_at(&ws.edges[q as usize], q, place).v;
                let want = f(position(&d, place));
                assert!(
                    (got - want).abs() <= 1e-12 * want.abs(),
                    "{q:?} at {:?}: {got} vs {want}",
                    place.pos
                );
                checked += 1;
            }
        }
        assert!(checked > 100, "{checked} averages checked");
        for pair in pairs {
            for at in edges_of(&d, pair) {
                let place = Place::edge(pair, at);
                if !interior(&place) {
                    continue;
                }
                let mut out = Lin::<8>::cst(0.0);
                let centre = |c: Cell| Lin::<1>::cst(f(position(&d, &Place::cell(c))));
                d.edge_interp(pair, at, centre, &mut out);
                let want = f(position(&d, &place));
                assert!(
                    (out.v - want).abs() <= 1e-12 * want.abs(),
                    "{pair:?} {at:?}: {} vs {want}",
                    out.v
                );
            }
        }
    }

    /// The along-bed limiter: van Albada's where the changes agree in sign
    /// (L = a where a = b, |L| ≤ 1.21 min(|a|, |b|)), nil where the cell is
    /// an extremum, and its partials those of finite differences.
    #[test]
    fn the_along_bed_limiter_is_van_albada_nil_at_extrema_and_differentiable() {
        let pairs = [
            (0.1, 0.1),
            (-0.02, -0.02),
            (0.1, 0.03),
            (0.03, 0.1),
            (0.2, -0.1),
            (-1e-3, 4e-3),
            (1e-10, 3e-10),
            (0.0, 0.0),
            (0.0, 0.05),
        ];
        for (a, b) in pairs {
            let (l, da, db) = limited_change(a, b);
            if a * b > 1e-12 {
                assert!(l.abs() <= 1.21 * a.abs().min(b.abs()), "{a} {b}: {l}");
                assert!(l * a > 0.0, "{a} {b}: {l} has the changes' sign");
            } else if a * b < -1e-12 {
                assert!(l.abs() < 1e-15, "{a} {b}: {l} at an extremum");
            }
            if a == b {
                assert!((l - a).abs() <= 1e-6 * a.abs() + 1e-12, "{a}: {l}");
            }
            let e = 1e-7 * (a.abs() + b.abs()).max(1e-9);
            let fd_a = (limited_change(a + e, b).0 - limited_change(a - e, b).0) / (2.0 * e);
            let fd_b = (limited_change(a, b + e).0 - limited_change(a, b - e).0) / (2.0 * e);
            assert!(
                (da - fd_a).abs() <= 1e-5 * (1.0 + fd_a.abs()),
                "{a} {b}: {da} {fd_a}"
            );
            assert!(
                (db - fd_b).abs() <= 1e-5 * (1.0 + fd_b.abs()),
                "{a} {b}: {db} {fd_b}"
            );
        }
    }

    /// The along-bed contents are second order: on a graded row of walled
    /// cells with φ linear in x, the grains' flux through an interior face
    /// carries φ at the face (to round-off), where the donor cell carries
    /// φ at the upstream cell's centre; next to a wall it is the donor.
    #[test]
    fn along_bed_contents_are_exact_on_a_linear_profile() {
        let x_axis = Axis::graded_both_ends(7, 0.07, 3.0, false);
        let grid = Grid::plane(x_axis.clone(), Axis::uniform(3, 3e-3, false));
        for order in [1, 2] {
            let numerics = Numerics {
                along_bed_order: order,
                ..Numerics::default()
            };
            let d = Discretisation::new(
                grid.clone(),
                Closures::montella2021(),
                [3.0, -9.0],
                true,
                &numerics,
            );
            let l = d.layout;
            let phi = |x: f64| 0.3 + 2.0 * x;
            let mut x = vec![0.0; l.len()];
            for i in 0..7 {
                for j in 0..3 {
                    x[l.idx(i, j, PHI)] = phi(x_axis.centre(i));
                }
            }
            for (f, u) in [(1, 1e-4), (3, 1e-4), (3, -1e-4), (6, -1e-4)] {
                for j in 0..3 {
                    x[l.idx(f, j, US)] = u;
                }
                let (solid, _) = d.x_face_fluxes(&x, f, 1, 0);
                let donor = if u > 0.0 { f - 1 } else { f };
                let next_to_a_wall = (u > 0.0 && f == 1) || (u < 0.0 && f == 6);
                let want = if order == 1 || next_to_a_wall {
                    phi(x_axis.centre(donor))
                } else {
                    phi(x_axis.face(f))
                };
                assert!(
                    (solid / u - want).abs() < 1e-9,
                    "order {order}, face {f}, u {u}: {} against {want}",
                    solid / u
                );
            }
        }
    }
}
