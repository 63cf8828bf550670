//! General sparse solver for grids that are not a single column.
//!
//! The Jacobian is assembled into a fixed compressed-column pattern. The
//! first assembly defines it; an entry outside it (a later assembly that
//! differentiates a term the first one held constant) is collected aside and
//! merged at the next solve, so the pattern only grows and settles after the
//! first steps. The symbolic LU analysis (fill-reducing column ordering,
//! elimination structure) is computed once per pattern and reused by every
//! numeric factorisation.
//!
//! Each solve equilibrates the rows, and the columns before a
//! factorisation (the unknowns span φ ~ 1, p ~ 10 Pa and velocities ~ 1e-3
//! m/s), then either
//! - [`Method::Direct`]: factors the scaled matrix (faer's sparse LU with
//!   partial pivoting) and solves; or
//! - [`Method::Krylov`]: runs GMRES on the row-scaled system, right-
//!   preconditioned by the last factors kept (of an earlier Jacobian: a
//!   lagged LU), and factors the current matrix only when GMRES does not
//!   reach its tolerance within its iteration limit; or
//! - [`Method::Columns`]: GMRES on the row-scaled system, right-
//!   preconditioned by a symmetric block Gauss–Seidel sweep over the
//!   current Jacobian's x-columns (each half of the box swept from its wall
//!   inward, then back, the halves on two threads), each column solved
//!   exactly by the banded LU of the 1-D path; solved directly when
//!   it does not converge, and after repeated failures a spell of the
//!   next systems (0, 1, 2, 4, … up to `FACTOR_SPELL`) by GMRES on the
//!   factors of that direct solve, as [`Method::Krylov`] does, before the
//!   sweep is tried again.
//!
//! Every preconditioner maps a row-scaled residual r to M⁻¹ r ≈ (R A)⁻¹ r =
//! A⁻¹ R⁻¹ r, so that R A M⁻¹ ≈ I whatever the rows' scales (docs/NUMERICS.md
//! §12).

use super::{BlockBanded, LinearError};
use crate::solver::layout::NV;
use crate::solver::lin::{Sink, WindowedSink};
use faer::prelude::{Reborrow, Solve};
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use rayon::prelude::*;
use std::ops::Range;

/// How [`SparseLu::solve`] solves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Method {
    /// A fresh numeric factorisation per solve.
    Direct,
    /// GMRES preconditioned by kept factors: stop when the row-scaled
    /// residual is below `tolerance` times the row-scaled right-hand side;
    /// refactor after `max_iterations` without convergence.
    Krylov {
        tolerance: f64,
        max_iterations: usize,
    },
    /// GMRES preconditioned by the current Jacobian's x-columns (a
    /// structured grid of `nx` × `ny` cells, unknowns as in
    /// [`crate::solver::layout`]), each column solved exactly by the banded
    /// LU of the 1-D path in a symmetric block Gauss–Seidel sweep
    /// (`SparseLu::column_sweeps`). Solved directly after
    /// `max_iterations` without convergence; after repeated failures the
    /// next systems are preconditioned by that solve's factors instead
    /// (a spell, `FACTOR_SPELL`).
    Columns {
        nx: usize,
        ny: usize,
        tolerance: f64,
        max_iterations: usize,
    },
}

/// Work counters of a sparse solver.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SparseStats {
    /// Symbolic analyses (one per pattern).
    pub analyses: usize,
    /// Numeric factorisations.
    pub factorisations: usize,
    /// Solves.
    pub solves: usize,
    /// GMRES iterations over all solves.
    pub krylov_iterations: usize,
    /// Krylov solves that did not converge and were solved directly.
    pub krylov_fallbacks: usize,
    /// Wall time of the numeric factorisations, nanoseconds.
    pub factorisation_ns: u64,
}

/// Kept factors with the equilibration they were computed under:
/// A_f ≈ R_f⁻¹ (L U) C_f⁻¹, so A_f⁻¹ v = C_f (L U)⁻¹ (R_f v).
struct Factor {
    lu: Lu<usize, f64>,
    row_scale: Vec<f64>,
    col_scale: Vec<f64>,
    /// The pattern and equilibrated values the factors came from, for a
    /// checkpoint: kept by the methods whose factors outlive their solve
    /// ([`SparseLu::keeps_factors`]).
    source: Option<(Vec<usize>, Vec<usize>, Vec<f64>)>,
}

/// The equilibrated matrix R_f A_f C_f of kept factors, on the pattern it
/// had then, with its scales: factoring it again gives the same factors.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FactoredMatrix {
    pub col_ptr: Vec<usize>,
    pub row_idx: Vec<usize>,
    pub scaled: Vec<f64>,
    pub row_scale: Vec<f64>,
    pub col_scale: Vec<f64>,
}

/// What a checkpoint keeps of a [`SparseLu`] so that a resumed run solves
/// as the uninterrupted one does, bit for bit. The pattern holds every entry
/// met so far, which depends on the run's history; the fill-reducing
/// ordering, and so the rounding of every LU factorisation (the direct
/// solves, the fallbacks of the iterative ones), depends on the pattern.
/// [`Method::Krylov`] also keeps factors across solves and steps, and
/// [`Method::Columns`] during a spell.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SparseState {
    pub col_ptr: Vec<usize>,
    pub row_idx: Vec<usize>,
    pub factor: Option<FactoredMatrix>,
}

pub struct SparseLu {
    n: usize,
    /// Compressed-column pattern: rows of column c are
    /// `row_idx[col_ptr[c]..col_ptr[c + 1]]`, increasing.
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    values: Vec<f64>,
    /// Entries met outside the pattern since the last solve: (col, row, value).
    extra: Vec<(usize, usize, f64)>,
    pattern: Option<SymbolicSparseColMat<usize>>,
    symbolic: Option<SymbolicLu<usize>>,
    factor: Option<Factor>,
    method: Method,
    /// The column blocks of [`Method::Columns`].
    columns: Vec<BlockBanded<NV>>,
    /// The work vectors of the sweep.
    sweep: SweepWork,
    /// The pattern by rows ([`Rows`]), for the row equilibration, the
    /// column blocks and GMRES's products: built at the first solve after
    /// the pattern changed, its values taken at every solve.
    rows: Option<Rows>,
    /// The entries of [`Method::Columns`] between x-columns, by the
    /// x-column of their row: (row within the column, the unknown by
    /// x-column as in [`SweepWork`], value); those to an x-column before the
    /// row's ([`BEFORE`]), then those to one after it ([`AFTER`]).
    couplings: Vec<[Couplings; 2]>,
    row_scale: Vec<f64>,
    col_scale: Vec<f64>,
    scaled: Vec<f64>,
    /// The windows' entries of a parallel assembly.
    parts: Vec<PartBuffer>,
    /// Entries of the pattern in the rows before each row (n + 1 of them).
    entries_before: Vec<usize>,
    /// The positions of a sequential assembly's additions.
    trail: Trail,
    /// Solves of [`Method::Columns`] left to be preconditioned by the
    /// kept factors after the sweep failed.
    factor_spell: usize,
    /// The length of the spell after the sweep's next failure.
    next_spell: usize,
    /// What a step under way changed, to be put back if it is abandoned
    /// ([`SparseLu::begin_step`]); none outside a step.
    mark: Option<StepMark>,
    pub stats: SparseStats,
}

/// The pattern and the kept factors as they were when a step began, taken
/// when the step first changes them (a pattern that has settled is never
/// copied).
#[derive(Default)]
struct StepMark {
    pattern: Option<(Vec<usize>, Vec<usize>)>,
    factor: Option<Option<Factor>>,
}

/// The entries one window of rows adds during a parallel assembly: its own
/// copy of the pattern's values and its entries outside the pattern.
#[derive(Default)]
struct PartBuffer {
    values: Vec<f64>,
    extra: Vec<(usize, usize, f64)>,
    trail: Trail,
}

/// Where in the pattern the additions of the last assembly went, in the
/// order they came. An assembly adds its terms in the same order as the one
/// before it (unless a switch of the discretisation changed which terms it
/// has), so each addition first tries its predecessor's position and only
/// searches the column when that is not its entry.
#[derive(Default)]
struct Trail {
    positions: Vec<u32>,
    next: usize,
}

impl Trail {
    /// The position of entry (`row`, `col`) in the pattern, if there.
    #[inline]
    fn locate(
        &mut self,
        col_ptr: &[usize],
        row_idx: &[usize],
        row: usize,
        col: usize,
    ) -> Option<usize> {
        let n = self.next;
        self.next += 1;
        let (a, b) = (col_ptr[col], col_ptr[col + 1]);
        if let Some(&k) = self.positions.get(n) {
            let k = k as usize;
            if (a..b).contains(&k) && row_idx[k] == row {
                return Some(k);
            }
        }
        let found = row_idx[a..b].binary_search(&row).ok().map(|k| a + k);
        // u32::MAX (never a position in range) for an entry outside the
        // pattern or beyond u32.
        let kept = found.map_or(u32::MAX, |k| u32::try_from(k).unwrap_or(u32::MAX));
        match self.positions.get_mut(n) {
            Some(p) => *p = kept,
            None => self.positions.push(kept),
        }
        found
    }
}

/// The sink of one window of rows ([`WindowedSink`]): entries of other rows
/// are dropped.
pub struct SparsePart<'a> {
    col_ptr: &'a [usize],
    row_idx: &'a [usize],
    rows: Range<usize>,
    values: &'a mut [f64],
    extra: &'a mut Vec<(usize, usize, f64)>,
    trail: &'a mut Trail,
}

impl Sink for SparsePart<'_> {
    #[inline]
    fn add(&mut self, row: usize, col: u32, value: f64) {
        if !self.rows.contains(&row) {
            return;
        }
        let c = col as usize;
        match self.trail.locate(self.col_ptr, self.row_idx, row, c) {
            Some(k) => self.values[k] += value,
            None => self.extra.push((c, row, value)),
        }
    }
}

impl WindowedSink for SparseLu {
    type Part<'a> = SparsePart<'a>;

    /// Each part adds into its own zeroed copy of the values; the copies are
    /// then added to the matrix entry by entry, each entry taken from the
    /// part of its row (which only wrote its rows: the copies are zero
    /// again), and the parts' entries outside the pattern are appended
    /// window after window, so that [`SparseLu::solve`] merges every entry's
    /// contributions in the order of one sequential assembly.
    fn fill_windows<T, F>(&mut self, windows: &[Range<usize>], items: &mut [T], fill: F)
    where
        T: Send,
        F: for<'p> Fn(&mut T, &mut SparsePart<'p>) + Sync,
    {
        assert_eq!(windows.len(), items.len(), "one item a window");
        debug_assert!(
            windows.first().is_some_and(|w| w.start == 0)
                && windows.last().is_some_and(|w| w.end == self.n)
                && windows.windows(2).all(|p| p[0].end == p[1].start),
            "the windows cover the rows in order: {windows:?}"
        );
        let nnz = self.row_idx.len();
        self.parts.resize_with(windows.len(), PartBuffer::default);
        let parts = &mut self.parts[..windows.len()];
        let (col_ptr, row_idx) = (&self.col_ptr[..], &self.row_idx[..]);
        parts
            .par_iter_mut()
            .zip(windows.par_iter())
            .zip(items.par_iter_mut())
            .for_each(|((buffer, rows), item)| {
                if buffer.values.len() != nnz {
                    buffer.values = vec![0.0; nnz];
                }
                buffer.extra.clear();
                buffer.trail.next = 0;
                let mut part = SparsePart {
                    col_ptr,
                    row_idx,
                    rows: rows.clone(),
                    values: &mut buffer.values,
                    extra: &mut buffer.extra,
                    trail: &mut buffer.trail,
                };
                fill(item, &mut part);
            });
        // The parts' values by chunk of entries, to take (and zero) an
        // entry from the part of its row.
        let mut chunks: Vec<Vec<&mut [f64]>> = Vec::new();
        for buffer in parts.iter_mut() {
            for (c, values) in buffer.values.chunks_mut(MERGE_CHUNK).enumerate() {
                if c == chunks.len() {
                    chunks.push(Vec::with_capacity(windows.len()));
                }
                chunks[c].push(values);
            }
        }
        let window_of = |row: usize| windows.partition_point(|w| w.end <= row);
        self.values
            .par_chunks_mut(MERGE_CHUNK)
            .zip(row_idx.par_chunks(MERGE_CHUNK))
            .zip(chunks.par_iter_mut())
            .for_each(|((values, rows), parts)| {
                for (k, (v, &row)) in values.iter_mut().zip(rows).enumerate() {
                    if let Some(part) = parts.get_mut(window_of(row)) {
                        *v += std::mem::take(&mut part[k]);
                    }
                }
            });
        for buffer in &mut self.parts[..windows.len()] {
            self.extra.append(&mut buffer.extra);
        }
    }

    fn entries_before(&self, row: usize) -> Option<usize> {
        (self.entries_before[self.n] > 0).then(|| self.entries_before[row])
    }
}

/// The longest spell of [`Method::Columns`] solves preconditioned by the
/// factors of the direct solve that followed a failed sweep, before the
/// sweep is tried again. A failure right after a spell doubles the next
/// spell (0, 1, 2, 4, … up to this), a sweep that converges ends the
/// doubling: where one sweep is a poor inverse (columns coupled as strongly
/// as the cells within one, as in a narrow periodic row) every solve would
/// otherwise fail first, while a large box whose sweep fails now and then
/// pays one factorisation a failure. Within a spell the systems are those
/// of the next Newton iterations and steps, close to the factored one:
/// GMRES on its factors takes a few iterations, and a system it does not
/// solve within the iteration limit is factored afresh (as
/// [`Method::Krylov`] does), its factors kept for the rest of the spell.
/// They are dropped when the spell ends.
const FACTOR_SPELL: usize = 32;

/// Entries of the pattern per task of the merge of a parallel assembly.
const MERGE_CHUNK: usize = 1 << 14;

/// Entries of one x-column's rows on one side of it: (row within the
/// column, the unknown by x-column as in [`SweepWork`], value).
type Couplings = Vec<(u32, u32, f64)>;

/// What right-preconditions a GMRES solve ([`SparseLu::gmres`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Preconditioner {
    /// One application of [`SparseLu::column_sweeps`] to the current matrix.
    Sweep,
    /// The kept factors (of an earlier matrix).
    Factors,
}

/// The couplings of a column to the x-columns before it and after it.
const BEFORE: usize = 0;
const AFTER: usize = 1;

/// The first x-column of the sweep's right half ([`SparseLu::column_sweeps`]):
/// half of them, fixed by the grid and not by the threads, so that the
/// sweep gives the same bits on any number of threads.
fn sweep_split(nx: usize) -> usize {
    nx.div_ceil(2)
}

/// The work vectors of [`SparseLu::column_sweeps`], by x-column (column i's
/// unknowns at i m .. (i + 1) m, m = ny NV): the iterate, its values after
/// the first pass, the columns' right-hand sides less their first pass's
/// couplings, and two columns of scratch for each half.
#[derive(Default)]
struct SweepWork {
    x: Vec<f64>,
    first: Vec<f64>,
    rhs: Vec<f64>,
    scratch: [(Vec<f64>, Vec<f64>); 2],
}

impl SweepWork {
    fn new(n: usize, m: usize) -> SweepWork {
        let column = || (vec![0.0; m], vec![0.0; m]);
        SweepWork {
            x: vec![0.0; n],
            first: vec![0.0; n],
            rhs: vec![0.0; n],
            scratch: [column(), column()],
        }
    }
}

/// One half of the x-columns in a pass of the sweep: its part of the
/// iterate and of the right-hand sides, from unknown `base` on.
struct Half<'a> {
    blocks: &'a [BlockBanded<NV>],
    couplings: &'a [[Couplings; 2]],
    m: usize,
    base: usize,
    x: &'a mut [f64],
    rhs: &'a mut [f64],
}

impl<'a> Half<'a> {
    /// The halves before and after x-column `split` of the iterate `x` and
    /// the right-hand sides `rhs` (m unknowns a column).
    fn split(
        blocks: &'a [BlockBanded<NV>],
        couplings: &'a [[Couplings; 2]],
        m: usize,
        split: usize,
        x: &'a mut [f64],
        rhs: &'a mut [f64],
    ) -> [Half<'a>; 2] {
        let (left_x, right_x) = x.split_at_mut(split * m);
        let (left_rhs, right_rhs) = rhs.split_at_mut(split * m);
        let half = |base, x, rhs| Half {
            blocks,
            couplings,
            m,
            base,
            x,
            rhs,
        };
        [
            half(0, left_x, left_rhs),
            half(split * m, right_x, right_rhs),
        ]
    }

    /// Solves the columns of `order` in turn, each with its couplings of
    /// `side` subtracted: to the half's latest values, and to the other
    /// half's values in `first` (the second pass; in the first pass a
    /// column reaches only its own half). The first pass subtracts into the
    /// kept right-hand side, the second into a copy of it.
    fn pass(
        &mut self,
        order: impl Iterator<Item = usize>,
        side: usize,
        first: Option<&[f64]>,
        (seg, work): &mut (Vec<f64>, Vec<f64>),
    ) {
        let (m, base) = (self.m, self.base);
        for i in order {
            let couplings = &self.couplings[i][side];
            let at = i * m - base;
            if first.is_some() && couplings.is_empty() {
                continue;
            }
            seg.copy_from_slice(&self.rhs[at..at + m]);
            for &(lr, c, a) in couplings {
                let c = c as usize;
                let xc = match c.checked_sub(base).filter(|&l| l < self.x.len()) {
                    Some(l) => self.x[l],
                    None => first.expect("the first pass stays in its half")[c],
                };
                seg[lr as usize] -= a * xc;
            }
            if first.is_none() {
                self.rhs[at..at + m].copy_from_slice(seg);
            }
            self.blocks[i].apply(seg, work);
            self.x[at..at + m].copy_from_slice(seg);
        }
    }
}

impl SparseLu {
    pub fn new(n: usize, method: Method) -> SparseLu {
        // Sequential factorisations: a fixed operation order keeps results
        // bit-identical. The cores are used by the assembly and by the
        // columns' path (x-columns, rows and fixed chunks in parallel).
        faer::set_global_parallelism(faer::Par::Seq);
        SparseLu {
            n,
            col_ptr: vec![0; n + 1],
            row_idx: Vec::new(),
            values: Vec::new(),
            extra: Vec::new(),
            pattern: None,
            symbolic: None,
            factor: None,
            columns: match method {
                Method::Columns { nx, ny, .. } => {
                    assert_eq!(nx * ny * NV, n, "the grid's unknowns");
                    (0..nx).map(|_| BlockBanded::new(ny)).collect()
                }
                _ => Vec::new(),
            },
            rows: None,
            sweep: match method {
                Method::Columns { ny, .. } => SweepWork::new(n, ny * NV),
                _ => SweepWork::default(),
            },
            couplings: match method {
                Method::Columns { nx, .. } => vec![[Vec::new(), Vec::new()]; nx],
                _ => Vec::new(),
            },
            method,
            row_scale: vec![0.0; n],
            col_scale: vec![0.0; n],
            scaled: Vec::new(),
            parts: Vec::new(),
            entries_before: vec![0; n + 1],
            trail: Trail::default(),
            factor_spell: 0,
            next_spell: 0,
            mark: None,
            stats: SparseStats::default(),
        }
    }

    /// Row equilibration factors of the last solve.
    pub fn row_scale(&self) -> &[f64] {
        &self.row_scale
    }

    /// Whether solves are iterative (GMRES) rather than direct.
    pub fn iterative(&self) -> bool {
        !matches!(self.method, Method::Direct)
    }

    /// Entries of the pattern.
    pub fn nonzeros(&self) -> usize {
        self.row_idx.len()
    }

    /// The spell of [`Method::Columns`] on kept factors: (solves left in it,
    /// the length of the next), for a checkpoint.
    pub fn spell(&self) -> (usize, usize) {
        (self.factor_spell, self.next_spell)
    }

    /// Restores [`Self::spell`] from a checkpoint, so that a resumed run
    /// solves its next systems as the uninterrupted one does.
    pub fn set_spell(&mut self, (left, next): (usize, usize)) {
        self.factor_spell = left.min(FACTOR_SPELL);
        self.next_spell = next.min(FACTOR_SPELL);
    }

    /// Zeroes the matrix for a new assembly (the pattern stays).
    pub fn clear(&mut self) {
        self.values.fill(0.0);
        self.extra.clear();
        self.trail.next = 0;
    }

    /// y = A x with the assembled (unscaled) matrix.
    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        for c in 0..self.n {
            let xc = x[c];
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                y[self.row_idx[k]] += self.values[k] * xc;
            }
        }
        for &(c, r, v) in &self.extra {
            y[r] += v * x[c];
        }
    }

    /// The assembled matrix as (column, row, value), sorted by column then
    /// row: the pattern's entries with those met outside it summed in, in
    /// the order they were added after the pattern's own value.
    pub fn entries(&self) -> Vec<(usize, usize, f64)> {
        let mut entries: Vec<(usize, usize, f64)> =
            Vec::with_capacity(self.row_idx.len() + self.extra.len());
        for c in 0..self.n {
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                entries.push((c, self.row_idx[k], self.values[k]));
            }
        }
        entries.extend_from_slice(&self.extra);
        // Stable: equal (col, row) keep their order of addition.
        entries.sort_by_key(|&(c, r, _)| (c, r));
        let mut merged: Vec<(usize, usize, f64)> = Vec::with_capacity(entries.len());
        for (c, r, v) in entries {
            match merged.last_mut() {
                Some(last) if (last.0, last.1) == (c, r) => last.2 += v,
                _ => merged.push((c, r, v)),
            }
        }
        merged
    }

    /// Marks the start of a step: the pattern and the kept factors it
    /// changes are put back by [`SparseLu::abandon_step`].
    pub fn begin_step(&mut self) {
        self.mark = Some(StepMark::default());
    }

    /// Ends the step begun last without putting anything back: the copies
    /// [`SparseLu::begin_step`] took (a pattern, factors replaced or
    /// dropped) are freed.
    pub fn end_step(&mut self) {
        self.mark = None;
    }

    /// Puts back the pattern and the kept factors of the step begun last
    /// (an interrupted step), so that the solver is as before it.
    pub fn abandon_step(&mut self) {
        let Some(mark) = self.mark.take() else {
            return;
        };
        if let Some((col_ptr, row_idx)) = mark.pattern {
            self.set_pattern(col_ptr, row_idx);
        }
        if let Some(factor) = mark.factor {
            self.factor = factor;
        }
    }

    /// Makes (`col_ptr`, `row_idx`) the pattern, its values zero and no
    /// entry outside it; the analyses are done again when needed.
    fn set_pattern(&mut self, col_ptr: Vec<usize>, row_idx: Vec<usize>) {
        self.col_ptr = col_ptr;
        self.row_idx = row_idx;
        self.values = vec![0.0; self.row_idx.len()];
        self.extra.clear();
        self.pattern_changed();
    }

    /// After a new pattern: the entries before each row counted again, and
    /// the analyses and the pattern by rows dropped (done again when needed).
    fn pattern_changed(&mut self) {
        self.entries_before.fill(0);
        for &r in &self.row_idx {
            self.entries_before[r + 1] += 1;
        }
        for r in 0..self.n {
            self.entries_before[r + 1] += self.entries_before[r];
        }
        self.pattern = None;
        self.symbolic = None;
        self.rows = None;
    }

    /// Merges the entries met outside the pattern into it ([`SparseLu::entries`]).
    fn merge_extra(&mut self) {
        if self.extra.is_empty() {
            return;
        }
        if let Some(mark) = &mut self.mark
            && mark.pattern.is_none()
        {
            mark.pattern = Some((self.col_ptr.clone(), self.row_idx.clone()));
        }
        let entries = self.entries();
        self.extra.clear();
        self.row_idx.clear();
        self.values.clear();
        self.col_ptr.fill(0);
        for (c, r, v) in entries {
            self.row_idx.push(r);
            self.values.push(v);
            self.col_ptr[c + 1] += 1;
        }
        for c in 0..self.n {
            self.col_ptr[c + 1] += self.col_ptr[c];
        }
        self.pattern_changed();
    }

    /// Row equilibration of the assembled values, from the pattern by rows
    /// ([`Rows`], brought up to date here).
    fn equilibrate(&mut self) -> Result<(), LinearError> {
        let rows = self
            .rows
            .get_or_insert_with(|| Rows::new(self.n, &self.col_ptr, &self.row_idx));
        rows.refresh(&self.values);
        let rows = &*rows;
        self.row_scale
            .par_chunks_mut(ROW_CHUNK)
            .enumerate()
            .for_each(|(c, scales)| {
                for (i, s) in scales.iter_mut().enumerate() {
                    let r = c * ROW_CHUNK + i;
                    let row = &rows.values[rows.ptr[r]..rows.ptr[r + 1]];
                    *s = row.iter().fold(0.0, |m: f64, v| m.max(v.abs()));
                }
            });
        if let Some(r) = self.row_scale.iter().position(|&v| v == 0.0) {
            return Err(LinearError::Sparse(format!("empty row {r}")));
        }
        for s in &mut self.row_scale {
            *s = 1.0 / *s;
        }
        Ok(())
    }

    /// Column equilibration of the row-equilibrated values into `scaled`,
    /// for a factorisation.
    fn equilibrate_columns(&mut self) {
        self.scaled.clear();
        for c in 0..self.n {
            let mut big = 0.0f64;
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                big = big.max((self.values[k] * self.row_scale[self.row_idx[k]]).abs());
            }
            self.col_scale[c] = if big > 0.0 { 1.0 / big } else { 1.0 };
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                let r = self.row_idx[k];
                self.scaled
                    .push(self.values[k] * self.row_scale[r] * self.col_scale[c]);
            }
        }
    }

    /// Factors the equilibrated matrix, analysing its pattern if new.
    fn factor(&mut self) -> Result<(), LinearError> {
        self.equilibrate_columns();
        let err = |e: &dyn std::fmt::Debug| LinearError::Sparse(format!("{e:?}"));
        if self.pattern.is_none() {
            self.pattern = Some(SymbolicSparseColMat::new_checked(
                self.n,
                self.n,
                self.col_ptr.clone(),
                None,
                self.row_idx.clone(),
            ));
        }
        let pattern = self.pattern.as_ref().expect("set above");
        if self.symbolic.is_none() {
            self.symbolic = Some(SymbolicLu::try_new(pattern.rb()).map_err(|e| err(&e))?);
            self.stats.analyses += 1;
        }
        let clock = std::time::Instant::now();
        let symbolic = self.symbolic.clone().expect("set above");
        let mat = SparseColMatRef::new(pattern.rb(), &self.scaled);
        let lu = Lu::try_new_with_symbolic(symbolic, mat).map_err(|e| err(&e))?;
        self.stats.factorisations += 1;
        self.stats.factorisation_ns +=
            u64::try_from(clock.elapsed().as_nanos()).unwrap_or(u64::MAX);
        let source = self.keeps_factors().then(|| {
            (
                self.col_ptr.clone(),
                self.row_idx.clone(),
                self.scaled.clone(),
            )
        });
        self.replace_factor(Some(Factor {
            lu,
            row_scale: self.row_scale.clone(),
            col_scale: self.col_scale.clone(),
            source,
        }));
        Ok(())
    }

    /// Whether factors can outlive the solve that made them (and so are
    /// kept with their source for a checkpoint, and marked for
    /// [`SparseLu::abandon_step`]): always with [`Method::Krylov`]; with
    /// [`Method::Columns`] those of every direct solve after a failed
    /// sweep, dropped at the end of that solve unless a spell follows.
    fn keeps_factors(&self) -> bool {
        !matches!(self.method, Method::Direct)
    }

    /// Makes `factor` the kept factors, the old ones marked for
    /// [`SparseLu::abandon_step`] the first time a step changes them.
    fn replace_factor(&mut self, factor: Option<Factor>) {
        let old = std::mem::replace(&mut self.factor, factor);
        let keeps = self.keeps_factors();
        if let Some(mark) = &mut self.mark
            && mark.factor.is_none()
            && keeps
        {
            mark.factor = Some(old);
        }
    }

    /// The solver's state for a checkpoint ([`SparseState`]).
    pub fn state(&self) -> SparseState {
        SparseState {
            col_ptr: self.col_ptr.clone(),
            row_idx: self.row_idx.clone(),
            factor: self.factor.as_ref().and_then(|f| {
                let (col_ptr, row_idx, scaled) = f.source.clone()?;
                Some(FactoredMatrix {
                    col_ptr,
                    row_idx,
                    scaled,
                    row_scale: f.row_scale.clone(),
                    col_scale: f.col_scale.clone(),
                })
            }),
        }
    }

    /// Restores a checkpointed [`SparseState`] into a solver of the same
    /// size that has not assembled yet: its pattern, and the kept factors
    /// (factored again from their matrix, not counted in the stats).
    pub fn restore(&mut self, state: SparseState) -> Result<(), LinearError> {
        let n = self.n;
        let bad = |what: &str| LinearError::Sparse(format!("checkpointed pattern: {what}"));
        let check = |col_ptr: &[usize], row_idx: &[usize]| {
            let ok = col_ptr.len() == n + 1
                && col_ptr[0] == 0
                && col_ptr[n] == row_idx.len()
                && col_ptr.windows(2).all(|w| w[0] <= w[1])
                && (0..n).all(|c| {
                    let rows = &row_idx[col_ptr[c]..col_ptr[c + 1]];
                    rows.windows(2).all(|w| w[0] < w[1]) && rows.last().is_none_or(|&r| r < n)
                });
            if ok {
                Ok(())
            } else {
                Err(bad(&format!(
                    "not a compressed-column pattern of {n} unknowns"
                )))
            }
        };
        check(&state.col_ptr, &state.row_idx)?;
        self.set_pattern(state.col_ptr, state.row_idx);
        self.factor = None;
        self.mark = None;
        if let Some(m) = state.factor {
            check(&m.col_ptr, &m.row_idx)?;
            if m.scaled.len() != m.row_idx.len() || m.row_scale.len() != n || m.col_scale.len() != n
            {
                return Err(bad("the kept factors' matrix has the wrong size"));
            }
            let err = |e: &dyn std::fmt::Debug| LinearError::Sparse(format!("{e:?}"));
            let pattern =
                SymbolicSparseColMat::new_checked(n, n, m.col_ptr.clone(), None, m.row_idx.clone());
            let symbolic = SymbolicLu::try_new(pattern.rb()).map_err(|e| err(&e))?;
            let lu =
                Lu::try_new_with_symbolic(symbolic, SparseColMatRef::new(pattern.rb(), &m.scaled))
                    .map_err(|e| err(&e))?;
            self.factor = Some(Factor {
                lu,
                row_scale: m.row_scale,
                col_scale: m.col_scale,
                source: Some((m.col_ptr, m.row_idx, m.scaled)),
            });
        }
        Ok(())
    }

    /// Assembles and factors the column blocks of the current matrix and
    /// sets aside its entries between x-columns, x-column by x-column in
    /// parallel from the pattern by rows. Each coupling list holds its
    /// entries by row and, within a row, by column: the order in which the
    /// sweep subtracts them from each row.
    fn factor_columns(&mut self) -> Result<(), LinearError> {
        let Method::Columns { nx, ny, .. } = self.method else {
            unreachable!("column blocks of another method")
        };
        let rows = self
            .rows
            .as_ref()
            .expect("brought up to date by equilibrate");
        let m = ny * NV;
        let local = |k: usize| {
            let (block, var) = (k / NV, k % NV);
            (block % nx, (block / nx) * NV + var)
        };
        // Every column is factored, and the first failure in x is reported,
        // whatever the threads did first.
        let factored: Vec<Result<(), LinearError>> = self
            .columns
            .par_iter_mut()
            .zip(self.couplings.par_iter_mut())
            .enumerate()
            .map(|(ir, (block, [before, after]))| {
                block.clear();
                before.clear();
                after.clear();
                for lr in 0..m {
                    let r = ((lr / NV) * nx + ir) * NV + lr % NV;
                    for k in rows.ptr[r]..rows.ptr[r + 1] {
                        let (ic, lc) = local(rows.col[k] as usize);
                        let value = rows.values[k];
                        if ic == ir {
                            block.add(lr, lc as u32, value);
                        } else {
                            let side = if ic > ir { &mut *after } else { &mut *before };
                            side.push((lr as u32, (ic * m + lc) as u32, value));
                        }
                    }
                }
                block.factorise()
            })
            .collect();
        factored.into_iter().collect()
    }

    /// x ← one symmetric block Gauss–Seidel sweep over the x-columns for
    /// A x = v (unscaled), from x = 0: each column solved exactly by its
    /// banded factors, with its neighbours' latest values, in two passes.
    ///
    /// The columns are split into two halves at [`sweep_split`]. In the
    /// first pass the left half is swept forward from the upper wall and the
    /// right half backward from the lower one; the columns still at zero do
    /// not count, so each half sees only itself. In the second pass each
    /// half sweeps back towards its own wall, with the other half's values
    /// of the first pass. So every column is solved twice and information
    /// crosses the whole box once each way, as in a forward-then-backward
    /// sweep, and the two halves of each pass are independent: they run on
    /// two threads with the same arithmetic as on one.
    ///
    /// Each column's right-hand side less its first pass's couplings is
    /// kept, as the columns they reach are not solved again before it: in
    /// the second pass only the other side's couplings are subtracted, and
    /// a column with none keeps its solution.
    ///
    /// `v` holds the right-hand side, divided by the current row scaling
    /// if `row_scaled` (GMRES's residuals), and becomes x: it is gathered
    /// by x-column before the sweep.
    fn column_sweeps(&mut self, v: &mut [f64], row_scaled: bool) {
        let Method::Columns { nx, ny, .. } = self.method else {
            unreachable!("column blocks of another method")
        };
        let m = ny * NV;
        let split = sweep_split(nx);
        let scale = row_scaled.then_some(&self.row_scale[..]);
        let w = &mut self.sweep;
        let b = &*v;
        w.rhs.par_chunks_mut(m).enumerate().for_each(|(i, rhs)| {
            for (j, seg) in rhs.chunks_exact_mut(NV).enumerate() {
                let k = (j * nx + i) * NV;
                match scale {
                    Some(s) => {
                        for (l, r) in seg.iter_mut().enumerate() {
                            *r = b[k + l] / s[k + l];
                        }
                    }
                    None => seg.copy_from_slice(&b[k..k + NV]),
                }
            }
        });
        w.x.fill(0.0);
        let (blocks, couplings) = (&self.columns[..], &self.couplings[..]);
        let [left_work, right_work] = &mut w.scratch;
        let [mut left, mut right] = Half::split(blocks, couplings, m, split, &mut w.x, &mut w.rhs);
        rayon::join(
            || left.pass(0..split, BEFORE, None, left_work),
            || right.pass((split..nx).rev(), AFTER, None, right_work),
        );
        w.first.copy_from_slice(&w.x);
        let first = &w.first[..];
        let [mut left, mut right] = Half::split(blocks, couplings, m, split, &mut w.x, &mut w.rhs);
        rayon::join(
            || left.pass((0..split).rev(), AFTER, Some(first), left_work),
            || right.pass(split..nx, BEFORE, Some(first), right_work),
        );
        let sweep = &w.x;
        v.par_chunks_mut(nx * NV).enumerate().for_each(|(j, row)| {
            for (i, seg) in row.chunks_exact_mut(NV).enumerate() {
                let l = i * m + j * NV;
                seg.copy_from_slice(&sweep[l..l + NV]);
            }
        });
    }

    /// x ≈ A⁻¹ v by one application of [`Method::Columns`]'s sweep to the
    /// unscaled `v`, its column blocks factored from the current matrix:
    /// the preconditioner alone, for studies of it
    /// (`examples/sweep_spectrum.rs`). The row scaling ([`Self::row_scale`])
    /// is that of the current matrix afterwards.
    pub fn column_sweep(&mut self, v: &[f64], x: &mut [f64]) -> Result<(), LinearError> {
        if !matches!(self.method, Method::Columns { .. }) {
            return Err(LinearError::Sparse(
                "the column sweep needs Method::Columns".into(),
            ));
        }
        self.merge_extra();
        self.equilibrate()?;
        self.factor_columns()?;
        x.copy_from_slice(v);
        self.column_sweeps(x, false);
        Ok(())
    }

    /// v ← M⁻¹ v ≈ (R A)⁻¹ v, the preconditioner `by`, for a row-scaled
    /// residual v (R the current row scaling).
    fn precondition(&mut self, v: &mut [f64], by: Preconditioner) {
        match by {
            Preconditioner::Sweep => {
                self.column_sweeps(v, true);
            }
            Preconditioner::Factors => {
                for (vk, s) in v.iter_mut().zip(&self.row_scale) {
                    *vk /= s;
                }
                self.apply_factor(v)
            }
        }
    }

    /// v ← A_f⁻¹ v with the kept factors.
    fn apply_factor(&self, v: &mut [f64]) {
        let f = self.factor.as_ref().expect("factors are kept");
        for (vi, s) in v.iter_mut().zip(&f.row_scale) {
            *vi *= s;
        }
        f.lu.solve_in_place(faer::ColMut::from_slice_mut(v));
        for (vi, s) in v.iter_mut().zip(&f.col_scale) {
            *vi *= s;
        }
    }

    /// Solves A x = b in place (b becomes x).
    pub fn solve(&mut self, b: &mut [f64]) -> Result<(), LinearError> {
        self.merge_extra();
        self.equilibrate()?;
        self.stats.solves += 1;
        let krylov = match self.method {
            Method::Krylov {
                tolerance,
                max_iterations,
            } if self.factor.is_some() => {
                Some((tolerance, max_iterations, Preconditioner::Factors))
            }
            Method::Columns {
                tolerance,
                max_iterations,
                ..
            } => {
                if self.factor_spell > 0 {
                    self.factor_spell -= 1;
                    self.factor.is_some().then_some((
                        tolerance,
                        max_iterations,
                        Preconditioner::Factors,
                    ))
                } else {
                    self.factor_columns()?;
                    Some((tolerance, max_iterations, Preconditioner::Sweep))
                }
            }
            _ => None,
        };
        let sweep = matches!(krylov, Some((_, _, Preconditioner::Sweep)));
        let solved = match krylov {
            Some((tolerance, max_iterations, by)) => {
                let (x, iterations) = self.gmres(b, tolerance, max_iterations, by);
                self.stats.krylov_iterations += iterations;
                if let Some(x) = x {
                    b.copy_from_slice(&x);
                    if sweep {
                        self.next_spell = 0;
                    }
                    true
                } else {
                    self.stats.krylov_fallbacks += 1;
                    false
                }
            }
            None => false,
        };
        if !solved {
            self.factor()?;
            self.apply_factor(b);
            if sweep {
                // The sweep failed: the next systems are preconditioned by
                // these factors, then the sweep is tried again; twice as
                // many if it fails again then.
                self.factor_spell = self.next_spell;
                self.next_spell = (2 * self.next_spell).clamp(1, FACTOR_SPELL);
            }
        }
        if matches!(self.method, Method::Columns { .. })
            && self.factor_spell == 0
            && self.factor.is_some()
        {
            // The spell is over (or there is none): its factors go.
            self.replace_factor(None);
        }
        if b.iter().any(|v| !v.is_finite()) {
            return Err(LinearError::Sparse("non-finite solution".into()));
        }
        Ok(())
    }

    /// GMRES (unrestarted, at most `max_it` iterations) on R A x = R b with
    /// R the current row scaling, right-preconditioned `by` the sweep or
    /// the kept factors; x0 = 0. Returns the solution if ‖R (b - A x)‖ ≤ tol ‖R b‖, and the
    /// iterations taken.
    fn gmres(
        &mut self,
        b: &[f64],
        tol: f64,
        max_it: usize,
        by: Preconditioner,
    ) -> (Option<Vec<f64>>, usize) {
        let n = self.n;
        let rs = self.row_scale.clone();
        let rs = &rs;
        let rows = self.rows.take().expect("brought up to date by equilibrate");
        let r0: Vec<f64> = b.iter().zip(rs).map(|(bi, s)| bi * s).collect();
        let beta = chunked_dot(&r0, &r0).sqrt();
        if beta == 0.0 {
            self.rows = Some(rows);
            return (Some(vec![0.0; n]), 0);
        }
        let target = tol * beta;
        // Arnoldi basis V, preconditioned directions Z (x = Σ y_k z_k),
        // Hessenberg columns with Givens rotations applied.
        let mut basis: Vec<Vec<f64>> = vec![r0.iter().map(|v| v / beta).collect()];
        let mut dirs: Vec<Vec<f64>> = Vec::new();
        let mut h: Vec<Vec<f64>> = Vec::new();
        let (mut cs, mut sn): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
        let mut g = vec![beta];
        let mut w = vec![0.0; n];
        for k in 0..max_it {
            let mut z = basis[k].clone();
            self.precondition(&mut z, by);
            rows.multiply_scaled(&z, rs, &mut w);
            // Modified Gram-Schmidt: each pass over w takes out one basis
            // vector's component and forms the next one's (the last pass,
            // w's norm).
            let mut col = vec![0.0; k + 2];
            let mut d = chunked_dot(&w, &basis[0]);
            for i in 0..=k {
                col[i] = d;
                d = subtract_and_dot(&mut w, d, &basis[i], basis.get(i + 1));
            }
            let hn = d.sqrt();
            col[k + 1] = hn;
            for i in 0..k {
                let (a, b) = (col[i], col[i + 1]);
                col[i] = cs[i] * a + sn[i] * b;
                col[i + 1] = -sn[i] * a + cs[i] * b;
            }
            let (a, b) = (col[k], col[k + 1]);
            let rho = a.hypot(b);
            let (c, s) = if rho == 0.0 {
                (1.0, 0.0)
            } else {
                (a / rho, b / rho)
            };
            cs.push(c);
            sn.push(s);
            col[k] = rho;
            col[k + 1] = 0.0;
            g.push(-s * g[k]);
            g[k] *= c;
            h.push(col);
            dirs.push(z);
            let residual = g[k + 1].abs();
            if residual <= target || hn == 0.0 {
                // Back substitution for y, x = Σ y_i z_i.
                let m = k + 1;
                let mut y = vec![0.0; m];
                for i in (0..m).rev() {
                    let mut s = g[i];
                    for (j, yj) in y.iter().enumerate().skip(i + 1) {
                        s -= h[j][i] * yj;
                    }
                    y[i] = s / h[i][i];
                }
                let mut x = vec![0.0; n];
                x.par_chunks_mut(VECTOR_CHUNK)
                    .enumerate()
                    .for_each(|(c, xs)| {
                        let at = c * VECTOR_CHUNK;
                        for (yi, z) in y.iter().zip(&dirs) {
                            for (xk, zk) in xs.iter_mut().zip(&z[at..]) {
                                *xk += yi * zk;
                            }
                        }
                    });
                self.rows = Some(rows);
                return (Some(x), m);
            }
            basis.push(w.par_iter().map(|v| v / hn).collect());
        }
        self.rows = Some(rows);
        (None, max_it)
    }
}

/// The assembled pattern by rows: row r's entries at `ptr[r]..ptr[r + 1]`
/// in increasing column, their positions in the compressed-column values,
/// and those values in row order (refreshed for each solve). Row r's
/// product adds its terms in the order [`SparseLu::multiply`] adds them to
/// y_r, so the two give the same bits, and the rows are independent: the
/// product runs in parallel.
struct Rows {
    ptr: Vec<usize>,
    col: Vec<u32>,
    pos: Vec<usize>,
    values: Vec<f64>,
}

impl Rows {
    fn new(n: usize, col_ptr: &[usize], row_idx: &[usize]) -> Rows {
        let nnz = row_idx.len();
        let mut ptr = vec![0; n + 1];
        for &r in row_idx {
            ptr[r + 1] += 1;
        }
        for r in 0..n {
            ptr[r + 1] += ptr[r];
        }
        let mut next = ptr.clone();
        let (mut col, mut pos) = (vec![0; nnz], vec![0; nnz]);
        for c in 0..n {
            for (k, &r) in row_idx
                .iter()
                .enumerate()
                .take(col_ptr[c + 1])
                .skip(col_ptr[c])
            {
                let at = next[r];
                (col[at], pos[at]) = (c as u32, k);
                next[r] += 1;
            }
        }
        Rows {
            ptr,
            col,
            pos,
            values: vec![0.0; nnz],
        }
    }

    /// Takes the current values of the compressed columns.
    fn refresh(&mut self, values: &[f64]) {
        self.values
            .par_chunks_mut(VECTOR_CHUNK)
            .zip(self.pos.par_chunks(VECTOR_CHUNK))
            .for_each(|(v, pos)| {
                for (vk, &k) in v.iter_mut().zip(pos) {
                    *vk = values[k];
                }
            });
    }

    /// y = R A x, R = diag(`scale`).
    fn multiply_scaled(&self, x: &[f64], scale: &[f64], y: &mut [f64]) {
        y.par_chunks_mut(ROW_CHUNK).enumerate().for_each(|(c, ys)| {
            for (i, yi) in ys.iter_mut().enumerate() {
                let r = c * ROW_CHUNK + i;
                let mut sum = 0.0;
                for k in self.ptr[r]..self.ptr[r + 1] {
                    sum += self.values[k] * x[self.col[k] as usize];
                }
                *yi = sum * scale[r];
            }
        });
    }
}

/// Rows per task of a parallel product ([`Rows::multiply_scaled`]).
const ROW_CHUNK: usize = 1 << 10;

/// Entries per task of GMRES's vector operations; the dot products add
/// their chunks' sums in order, so that they do not depend on the threads.
const VECTOR_CHUNK: usize = 1 << 12;

/// Σ a_k b_k by chunks of [`VECTOR_CHUNK`], in parallel, the chunks' sums
/// added in order.
fn chunked_dot(a: &[f64], b: &[f64]) -> f64 {
    let sums: Vec<f64> = a
        .par_chunks(VECTOR_CHUNK)
        .zip(b.par_chunks(VECTOR_CHUNK))
        .map(|(a, b)| dot(a, b))
        .collect();
    sums.iter().sum()
}

/// w ← w − d v and then w · next (w · w without `next`), in one pass
/// over w by chunks as [`chunked_dot`].
fn subtract_and_dot(w: &mut [f64], d: f64, v: &[f64], next: Option<&Vec<f64>>) -> f64 {
    let sums: Vec<f64> = w
        .par_chunks_mut(VECTOR_CHUNK)
        .zip(v.par_chunks(VECTOR_CHUNK))
        .enumerate()
        .map(|(c, (w, v))| {
            for (wi, vi) in w.iter_mut().zip(v) {
                *wi -= d * vi;
            }
            match next {
                Some(u) => dot(w, &u[c * VECTOR_CHUNK..(c * VECTOR_CHUNK + w.len())]),
                None => dot(w, w),
            }
        })
        .collect();
    sums.iter().sum()
}

/// Σ a_k b_k in eight interleaved partial sums, added in a fixed order: it
/// vectorises (a single running sum cannot be reordered) and gives the same
/// bits on every run.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    const L: usize = 8;
    let mut acc = [0.0f64; L];
    let (ca, cb) = (a.chunks_exact(L), b.chunks_exact(L));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..L {
            acc[l] += x[l] * y[l];
        }
    }
    let mut sum = ra.iter().zip(rb).map(|(x, y)| x * y).sum::<f64>();
    for v in acc {
        sum += v;
    }
    sum
}

impl Sink for SparseLu {
    #[inline]
    fn add(&mut self, row: usize, col: u32, value: f64) {
        let c = col as usize;
        match self.trail.locate(&self.col_ptr, &self.row_idx, row, c) {
            Some(k) => self.values[k] += value,
            None => self.extra.push((c, row, value)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(a: &mut SparseLu, entries: &[(usize, u32, f64)]) {
        a.clear();
        for &(r, c, v) in entries {
            a.add(r, c, v);
        }
    }

    #[test]
    fn solves_small_system() {
        let mut a = SparseLu::new(3, Method::Direct);
        fill(
            &mut a,
            &[
                (0, 1, 2.0),
                (1, 0, 1e9),
                (1, 1, 1.0),
                (2, 2, 1e-4),
                (2, 0, 3.0),
                (0, 0, 0.0),
            ],
        );
        let x = [1.0, 2.0, 3.0];
        let mut b = [0.0; 3];
        a.multiply(&x, &mut b);
        a.solve(&mut b).unwrap();
        for k in 0..3 {
            assert!((b[k] - x[k]).abs() < 1e-9 * x[k].abs().max(1.0), "{b:?}");
        }
    }

    #[test]
    fn the_pattern_grows_and_its_analysis_is_reused() {
        let mut a = SparseLu::new(3, Method::Direct);
        let first = [(0, 0, 2.0), (1, 1, 3.0), (2, 2, 4.0), (0, 0, 1.0)];
        fill(&mut a, &first);
        let mut b = [3.0, 3.0, 4.0];
        a.solve(&mut b).unwrap();
        assert_eq!(b, [1.0, 1.0, 1.0]);
        assert_eq!((a.nonzeros(), a.stats.analyses), (3, 1));
        // The same entries again: the analysis is kept.
        fill(&mut a, &first);
        let mut b = [3.0, 3.0, 4.0];
        a.solve(&mut b).unwrap();
        assert_eq!((a.stats.analyses, a.stats.factorisations), (1, 2));
        // A new entry: merged, analysed once more; duplicates still summed.
        fill(
            &mut a,
            &[
                (0, 0, 3.0),
                (1, 1, 3.0),
                (2, 2, 4.0),
                (2, 0, 1.0),
                (2, 0, 1.0),
            ],
        );
        let x = [1.0, 2.0, 3.0];
        let mut b = [0.0; 3];
        a.multiply(&x, &mut b);
        assert_eq!(b, [3.0, 6.0, 14.0]);
        a.solve(&mut b).unwrap();
        assert_eq!((a.nonzeros(), a.stats.analyses), (4, 2));
        for k in 0..3 {
            assert!((b[k] - x[k]).abs() < 1e-14, "{b:?}");
        }
        // Fewer entries than the pattern: the missing ones are zeros.
        fill(&mut a, &first);
        let mut b = [3.0, 3.0, 4.0];
        a.solve(&mut b).unwrap();
        assert_eq!(b, [1.0, 1.0, 1.0]);
        assert_eq!(a.stats.analyses, 2);
    }

    /// Additions in another order than the last assembly's (a discretisation
    /// switch inserting or dropping terms) still land on their own entries.
    #[test]
    fn additions_out_of_the_last_order_find_their_entries() {
        let terms: Vec<(usize, u32, f64)> = (0..40)
            .map(|k| ((k * 7) % 10, ((k * 3) % 10) as u32, 1.0 + k as f64))
            .collect();
        let assembled = |order: &[(usize, u32, f64)], a: &mut SparseLu| {
            fill(a, order);
            a.entries()
        };
        let mut a = SparseLu::new(10, Method::Direct);
        let fresh = assembled(&terms, &mut a);
        a.merge_extra();
        // Shifted by one term, reversed, one term dropped and put back.
        let mut shifted = terms.clone();
        shifted.rotate_left(1);
        let mut reversed = terms.clone();
        reversed.reverse();
        for order in [&terms, &shifted, &reversed, &terms] {
            let mut sorted = assembled(order, &mut a);
            sorted.iter_mut().for_each(|e| e.2 = (e.2 * 1e6).round());
            let mut want = fresh.clone();
            want.iter_mut().for_each(|e| e.2 = (e.2 * 1e6).round());
            assert_eq!(sorted, want);
            assert!(a.extra.is_empty(), "all within the pattern");
        }
        assert_eq!(assembled(&terms[1..], &mut a).len(), fresh.len());
    }

    /// A 2-D Laplacian-like operator with a varying coefficient.
    fn operator(a: &mut SparseLu, m: usize, scale: f64) {
        a.clear();
        for i in 0..m {
            for j in 0..m {
                let k = i * m + j;
                let c = 1.0 + scale * ((i * 7 + j * 3) % 5) as f64;
                a.add(k, k as u32, 4.0 * c + 0.1);
                for (di, dj) in [(0i64, 1i64), (1, 0), (0, -1), (-1, 0)] {
                    let (ii, jj) = (i as i64 + di, j as i64 + dj);
                    if (0..m as i64).contains(&ii) && (0..m as i64).contains(&jj) {
                        a.add(k, (ii as usize * m + jj as usize) as u32, -c);
                    }
                }
            }
        }
    }

    #[test]
    fn krylov_with_lagged_factors_matches_the_direct_solve() {
        let m = 12;
        let n = m * m;
        let method = Method::Krylov {
            tolerance: 1e-12,
            max_iterations: 30,
        };
        let mut k = SparseLu::new(n, method);
        let mut d = SparseLu::new(n, Method::Direct);
        let rhs: Vec<f64> = (0..n).map(|i| ((i * 13) % 7) as f64 - 3.0).collect();
        // First solve factors; the second reuses those factors for a
        // matrix 5 % different.
        operator(&mut k, m, 0.0);
        let mut b = rhs.clone();
        k.solve(&mut b).unwrap();
        operator(&mut k, m, 0.05);
        operator(&mut d, m, 0.05);
        let mut x = rhs.clone();
        k.solve(&mut x).unwrap();
        let mut y = rhs.clone();
        d.solve(&mut y).unwrap();
        assert_eq!(k.stats.factorisations, 1);
        assert!(k.stats.krylov_iterations <= 15, "{:?}", k.stats);
        let big = y.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (a, b) in x.iter().zip(&y) {
            assert!((a - b).abs() <= 1e-9 * big, "{a} {b}");
        }
        // A matrix too far from the factors: the limit is hit, it refactors.
        operator(&mut k, m, 5.0);
        k.method = Method::Krylov {
            tolerance: 1e-12,
            max_iterations: 2,
        };
        let mut x = rhs.clone();
        k.solve(&mut x).unwrap();
        assert_eq!((k.stats.factorisations, k.stats.krylov_fallbacks), (2, 1));
    }

    /// The column method on `nx` × `ny` cells with two GMRES iterations at
    /// most (tolerance 1e-13), and a right-hand side for it.
    fn short_sweeps(nx: usize, ny: usize) -> (SparseLu, Vec<f64>) {
        let n = nx * ny * NV;
        let method = Method::Columns {
            nx,
            ny,
            tolerance: 1e-13,
            max_iterations: 2,
        };
        let rhs = (0..n).map(|i| ((i * 13) % 7) as f64 - 3.0).collect();
        (SparseLu::new(n, method), rhs)
    }

    /// Assembles `nx` (1 or 2) columns of `ny` cells of NV unknowns into
    /// `a`: diagonal 4 + (k mod 5), each row coupled to the one above and
    /// below within its column and, with two columns, by `-coupling` to the
    /// same unknown of the other column.
    fn coupled_columns(a: &mut SparseLu, nx: usize, ny: usize, coupling: f64) {
        a.clear();
        for k in 0..nx * ny * NV {
            a.add(k, k as u32, 4.0 + (k % 5) as f64);
            let (b, v) = (k / NV, k % NV);
            let (i, j) = (b % nx, b / nx);
            if nx == 2 {
                a.add(k, ((j * nx + (1 - i)) * NV + v) as u32, -coupling);
            }
            if j + 1 < ny {
                a.add(k, (k + nx * NV) as u32, -1.0);
                a.add(k + nx * NV, k as u32, -0.5);
            }
        }
    }

    /// Where the column sweep fails, the system is solved directly and the
    /// next ones by GMRES on its factors (no sweep, no factorisation while
    /// they solve them), then the sweep is tried again; every solution is
    /// the direct one.
    #[test]
    fn after_a_failed_sweep_the_columns_method_solves_on_the_kept_factors_for_a_spell() {
        let (nx, ny) = (2, 3);
        let n = nx * ny * NV;
        // Two columns coupled as strongly as the cells within one, unknown
        // by unknown, so that one sweep is far from the inverse.
        let assemble = |a: &mut SparseLu| coupled_columns(a, nx, ny, 1.5);
        let (mut c, rhs) = short_sweeps(nx, ny);
        let mut d = SparseLu::new(n, Method::Direct);
        assemble(&mut d);
        let mut want = rhs.clone();
        d.solve(&mut want).unwrap();
        let solve = |c: &mut SparseLu| {
            assemble(c);
            let mut x = rhs.clone();
            c.solve(&mut x).unwrap();
            for (a, b) in x.iter().zip(&want) {
                assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} {b}");
            }
        };
        // Failure k (k = 1, 2, …) is followed by a spell of 0, 1, 2, 4, …
        // solves, at most FACTOR_SPELL, each one GMRES iteration on the
        // failure's factors (the same matrix).
        let mut spell = 0;
        let (mut iterations, mut factorisations) = (0, 0);
        for failure in 1..=8 {
            solve(&mut c);
            iterations += 2;
            factorisations += 1;
            assert_eq!(
                (c.stats.krylov_iterations, c.stats.krylov_fallbacks),
                (iterations, failure),
                "failure {failure}"
            );
            assert!(c.factor.is_some() == (spell > 0), "kept only for a spell");
            for _ in 0..spell {
                solve(&mut c);
            }
            iterations += spell;
            assert_eq!(
                c.stats.krylov_iterations, iterations,
                "one iteration a solve of the spell"
            );
            assert_eq!(c.stats.factorisations, factorisations);
            assert!(c.factor.is_none(), "dropped at the spell's end");
            spell = (2 * spell).clamp(1, FACTOR_SPELL);
        }
        assert_eq!(spell, FACTOR_SPELL);
    }

    /// A system of the spell that GMRES does not solve on the kept factors
    /// within the limit is factored afresh, and those factors serve the
    /// rest of the spell.
    #[test]
    fn a_spell_refactors_a_system_its_factors_do_not_solve() {
        let (nx, ny) = (2, 3);
        let n = nx * ny * NV;
        let (mut c, rhs) = short_sweeps(nx, ny);
        let solve = |c: &mut SparseLu, k: f64| {
            coupled_columns(c, nx, ny, k);
            let mut x = rhs.clone();
            c.solve(&mut x).unwrap();
            let mut d = SparseLu::new(n, Method::Direct);
            coupled_columns(&mut d, nx, ny, k);
            let mut want = rhs.clone();
            d.solve(&mut want).unwrap();
            for (a, b) in x.iter().zip(&want) {
                assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} {b}");
            }
            (c.stats.factorisations, c.stats.krylov_fallbacks)
        };
        // Fail, fail (spell 0), spell of 1, fail: a spell of 2 follows.
        for k in [1.5, 1.5, 1.5, 1.5] {
            solve(&mut c, k);
        }
        assert_eq!(c.spell(), (2, 4));
        assert_eq!(c.stats.factorisations, 3);
        // Far from the kept factors: two iterations do not solve it.
        assert_eq!(solve(&mut c, 3.0), (4, 4));
        // The same matrix again: its new factors solve it.
        assert_eq!(solve(&mut c, 3.0), (4, 4));
        assert_eq!(c.spell().0, 0);
        assert!(c.factor.is_none());
    }

    /// An abandoned step puts back the spell's factors it replaced or
    /// dropped.
    #[test]
    fn an_abandoned_step_puts_back_the_spell_factors() {
        let (nx, ny) = (2, 3);
        let (mut c, rhs) = short_sweeps(nx, ny);
        let solve = |c: &mut SparseLu, k: f64| {
            coupled_columns(c, nx, ny, k);
            let mut x = rhs.clone();
            c.solve(&mut x).unwrap();
        };
        // Fail, fail (spell 0), spell of 1, fail: a spell of 2 follows.
        for k in [1.5, 1.5, 1.5, 1.5] {
            solve(&mut c, k);
        }
        assert!(c.state().factor.is_some());
        // Refactored inside the spell, then dropped at its end.
        for (last, k) in [(1, 3.0), (0, 3.0)] {
            let kept = c.state();
            c.begin_step();
            let spell = c.spell();
            solve(&mut c, k);
            assert_eq!(c.spell().0, last);
            assert!(c.state() != kept);
            c.abandon_step();
            c.set_spell(spell);
            assert!(c.state() == kept);
            c.begin_step();
            solve(&mut c, k);
        }
        assert!(c.state().factor.is_none());
    }

    /// A sweep that converges ends the doubling: the next failure is
    /// followed by no spell. A solver given another's spell and kept
    /// factors (a resumed run) solves as it does, with the same bits.
    #[test]
    fn a_converged_sweep_resets_the_spell() {
        let (nx, ny) = (2, 3);
        let n = nx * ny * NV;
        // Columns coupled strongly (one sweep far from the inverse) or
        // weakly (a few GMRES iterations).
        let assemble = |a: &mut SparseLu, k: f64| coupled_columns(a, nx, ny, k);
        let (mut c, rhs) = short_sweeps(nx, ny);
        let method = c.method;
        let solve = |c: &mut SparseLu, k: f64| {
            assemble(c, k);
            let mut x = rhs.clone();
            c.solve(&mut x).unwrap();
            c.stats
        };
        // Fail, fail (spell 0), spell of 1, fail: the next spell would be 2.
        for k in [1.5, 1.5, 1.5, 1.5] {
            solve(&mut c, k);
        }
        let spell = c.spell();
        assert_eq!(spell, (2, 4));
        let mut resumed = SparseLu::new(n, method);
        resumed.restore(c.state()).unwrap();
        resumed.set_spell(spell);
        let (mut a, mut b) = (rhs.clone(), rhs.clone());
        for (m, x) in [(&mut c, &mut a), (&mut resumed, &mut b)] {
            assemble(m, 1.5);
            m.solve(x).unwrap();
        }
        assert_eq!(
            (
                resumed.stats.factorisations,
                resumed.stats.krylov_iterations
            ),
            (0, 1),
            "inside the spell, on the restored factors"
        );
        assert!(a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()));
        assert_eq!(resumed.spell(), c.spell());
        let before = solve(&mut c, 1.5);
        assert_eq!(before.krylov_fallbacks, 3, "inside the spell of 2");
        // A weak coupling converges; then a failure has no spell after it.
        let converged = solve(&mut c, 1e-3);
        assert_eq!(converged.krylov_fallbacks, 3);
        assert!(converged.krylov_iterations > before.krylov_iterations);
        assert_eq!(solve(&mut c, 1.5).krylov_fallbacks, 4);
        assert_eq!(solve(&mut c, 1.5).krylov_fallbacks, 5, "no spell after it");
    }

    /// The sweep alone: exact on one column (its banded factors), a
    /// contraction on two coupled columns (one symmetric sweep removes
    /// most of the error), refused for another method.
    #[test]
    fn the_column_sweep_alone_is_the_preconditioner() {
        for nx in [1, 2] {
            let ny = 3;
            let n = nx * ny * NV;
            let assemble = |a: &mut SparseLu| coupled_columns(a, nx, ny, 0.5);
            let mut c = SparseLu::new(
                n,
                Method::Columns {
                    nx,
                    ny,
                    tolerance: 1e-12,
                    max_iterations: 10,
                },
            );
            let mut d = SparseLu::new(n, Method::Direct);
            assemble(&mut c);
            assemble(&mut d);
            let rhs: Vec<f64> = (0..n).map(|i| ((i * 13) % 7) as f64 - 3.0).collect();
            let mut want = rhs.clone();
            d.solve(&mut want).unwrap();
            let mut x = vec![0.0; n];
            c.column_sweep(&rhs, &mut x).unwrap();
            let err = x
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let big = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if nx == 1 {
                assert!(err <= 1e-13 * big, "one column: {err:e} of {big:e}");
            } else {
                assert!(
                    err > 1e-6 * big && err < 0.2 * big,
                    "two columns: {err:e} of {big:e}"
                );
            }
            assert!(d.column_sweep(&rhs, &mut x).is_err());
        }
    }

    /// `nx` columns coupled to their neighbours one and two columns away
    /// on one side only (`forward`: to the columns before them, else after
    /// them): block triangular along x.
    fn one_sided_columns(a: &mut SparseLu, nx: usize, ny: usize, forward: bool) {
        a.clear();
        for k in 0..nx * ny * NV {
            a.add(k, k as u32, 4.0 + (k % 5) as f64);
            let (b, v) = (k / NV, k % NV);
            let (i, j) = (b % nx, b / nx);
            for reach in [1, 2] {
                let other = if forward {
                    i.checked_sub(reach)
                } else {
                    Some(i + reach)
                };
                if let Some(o) = other.filter(|&o| o < nx) {
                    let c = (j * nx + o) * NV + (v + reach) % NV;
                    a.add(k, c as u32, -0.7 / reach as f64);
                }
            }
            if j + 1 < ny {
                a.add(k, (k + nx * NV) as u32, -1.0);
                a.add(k + nx * NV, k as u32, -0.5);
            }
        }
    }

    /// The two-pass sweep over two halves is exact where the columns are
    /// coupled to one side only, as a forward-then-backward sweep is: the
    /// left half's forward pass (or the right half's backward one) solves
    /// its half, and the other half's second pass, which sees it, solves
    /// the rest. On odd and even numbers of columns, and on 1 and 2 threads
    /// with the same bits.
    #[test]
    fn the_sweep_is_exact_on_columns_coupled_to_one_side() {
        for nx in [2, 3, 6, 7] {
            for forward in [true, false] {
                let ny = 3;
                let n = nx * ny * NV;
                let method = Method::Columns {
                    nx,
                    ny,
                    tolerance: 1e-12,
                    max_iterations: 10,
                };
                let mut d = SparseLu::new(n, Method::Direct);
                one_sided_columns(&mut d, nx, ny, forward);
                let rhs: Vec<f64> = (0..n).map(|i| ((i * 13) % 7) as f64 - 3.0).collect();
                let mut want = rhs.clone();
                d.solve(&mut want).unwrap();
                let big = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let mut runs = Vec::new();
                for threads in [1, 2] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .expect("a pool");
                    let mut c = SparseLu::new(n, method);
                    one_sided_columns(&mut c, nx, ny, forward);
                    let mut x = vec![0.0; n];
                    pool.install(|| c.column_sweep(&rhs, &mut x)).unwrap();
                    let err = x
                        .iter()
                        .zip(&want)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    assert!(err <= 1e-13 * big, "nx {nx}, forward {forward}: {err:e}");
                    runs.push(x.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
                }
                assert_eq!(runs[0], runs[1], "nx {nx}: the threads changed the bits");
            }
        }
    }

    /// GMRES's product by rows is the column-wise product bit for bit, and
    /// its chunked vector operations give the same bits on any number of
    /// threads, on vectors of several chunks.
    #[test]
    fn the_product_by_rows_is_the_product_by_columns() {
        let n = 3 * VECTOR_CHUNK + 17;
        let mut a = SparseLu::new(n, Method::Direct);
        let value = |k: usize| ((k * 7919) % 1013) as f64 / 97.0 - 5.0;
        for k in 0..n {
            a.add(k, k as u32, 10.0 + value(k));
            for step in [1, 37, 1500] {
                a.add(k, ((k + step) % n) as u32, value(k + step));
                a.add((k * 3 + step) % n, k as u32, -value(k * step));
            }
        }
        a.merge_extra();
        let x: Vec<f64> = (0..n).map(|k| value(3 * k + 1)).collect();
        let mut by_columns = vec![0.0; n];
        a.multiply(&x, &mut by_columns);
        let mut rows = Rows::new(n, &a.col_ptr, &a.row_idx);
        rows.refresh(&a.values);
        let ones = vec![1.0; n];
        let mut results = Vec::new();
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool");
            let (y, dots) = pool.install(|| {
                let mut y = vec![0.0; n];
                rows.multiply_scaled(&x, &ones, &mut y);
                let mut w = y.clone();
                let d = chunked_dot(&w, &x);
                let next = x.clone();
                let e = subtract_and_dot(&mut w, d, &x, Some(&next));
                let f = subtract_and_dot(&mut w, e, &next, None);
                (y, [d, e, f].map(f64::to_bits))
            });
            let bits: Vec<u64> = y.iter().map(|v| v.to_bits()).collect();
            let want: Vec<u64> = by_columns.iter().map(|v| v.to_bits()).collect();
            assert!(bits == want, "{threads} threads: the products differ");
            results.push(dots);
        }
        assert!(results.iter().all(|r| *r == results[0]), "{results:?}");
    }
}
