//! Block-banded solver for the single-column (1-D) grid.
//!
//! Unknowns are ordered by row of cells; each row holds `M` unknowns. The
//! Jacobian of a column is block tridiagonal (L_j, D_j, U_j) plus a few
//! columns of the blocks two rows away (L2_j, U2_j): the weight rule reaches
//! the cell two above a face, and the corner strain rates the face two
//! below (docs/NUMERICS.md §4). After row and column equilibration, block
//! Gaussian elimination without fill beyond that band runs row by row:
//!   L'_j = L_j - L2_j X_{j-2},
//!   D'_j = D_j - L2_j Z_{j-2} - L'_j X_{j-1},
//!   U'_j = U_j - L'_j Z_{j-1},
//!   X_j = D'_j⁻¹ U'_j,  Z_j = D'_j⁻¹ U2_j,
//! with D'_j inverted explicitly (Gauss–Jordan, partial pivoting), then
//! back-substitution x_j = y_j - X_j x_{j+1} - Z_j x_{j+2}: O(n M³), and
//! the outer blocks cost only their non-zero columns (tracked as masks).
//! Blocks are stored by columns (`block[c][r]` is entry (r, c)), so that
//! every kernel runs over contiguous columns of M values and vectorises.
//! The discretisation of a column couples no rows farther apart; an entry
//! beyond the band is a programming error (it panics).
//! Blocks have a compile-time size so that the inner loops unroll.
//!
//! The rows are stored and eliminated in *reverse* order (internal row
//! i = n-1-j holds physical block row j): elimination runs from the top of
//! the column down, so the factors of the top rows do not depend on the
//! rows below them. That is what [`BlockBanded::freeze_rows_from`] uses:
//! the rows of clear fluid above a bed are linear, and within one Newton
//! solve their factors can be kept while only the rows below are assembled
//! and factored again (docs/NUMERICS.md §4).

use super::LinearError;
use crate::solver::lin::Sink;

/// An M×M block stored by columns: `b[c][r]` is entry (r, c).
type Block<const M: usize> = [[f64; M]; M];

pub struct BlockBanded<const M: usize> {
    n: usize,
    /// Blocks coupling row j to rows j-2 (`lower2`), j-1, j, j+1, j+2 (`upper2`).
    lower2: Vec<Block<M>>,
    lower: Vec<Block<M>>,
    diag: Vec<Block<M>>,
    upper: Vec<Block<M>>,
    upper2: Vec<Block<M>>,
    /// Bit c set: column c of `lower2[j]` / `upper2[j]` may be non-zero.
    lower2_cols: Vec<u32>,
    upper2_cols: Vec<u32>,
    /// X_j = D'_j⁻¹ U'_j and Z_j = D'_j⁻¹ U2_j of the factorisation
    /// (`diag` then holds D'_j⁻¹, `lower` the reduced L'_j).
    x: Vec<Block<M>>,
    z: Vec<Block<M>>,
    row_scale_internal: Vec<f64>,
    col_scale: Vec<f64>,
    /// Internal rows `0..frozen` keep the factors of an earlier
    /// factorisation: `add` drops their entries, `clear` keeps them, and
    /// `solve` equilibrates and factors only the rows after them.
    frozen: usize,
    /// Whether the rows hold the factors of a successful factorisation.
    factored: bool,
    /// `row_scale_internal` in physical order (for the caller's merit).
    row_scale_physical: Vec<f64>,
    /// The right-hand side in internal order.
    work: Vec<f64>,
}

/// y += A x.
#[inline(always)]
fn mat_vec_add<const M: usize>(a: &Block<M>, x: &[f64; M], y: &mut [f64; M]) {
    for c in 0..M {
        let xc = x[c];
        for r in 0..M {
            y[r] += a[c][r] * xc;
        }
    }
}

/// y -= A x.
#[inline(always)]
fn mat_vec_sub<const M: usize>(a: &Block<M>, x: &[f64; M], y: &mut [f64; M]) {
    for c in 0..M {
        let xc = x[c];
        for r in 0..M {
            y[r] -= a[c][r] * xc;
        }
    }
}

/// C -= A B.
#[inline(always)]
fn mat_mul_sub<const M: usize>(a: &Block<M>, b: &Block<M>, c: &mut Block<M>) {
    for k in 0..M {
        for i in 0..M {
            let bik = b[k][i];
            for r in 0..M {
                c[k][r] -= a[i][r] * bik;
            }
        }
    }
}

/// C = A B.
#[inline(always)]
fn mat_mul_into<const M: usize>(a: &Block<M>, b: &Block<M>, c: &mut Block<M>) {
    *c = [[0.0; M]; M];
    for k in 0..M {
        for i in 0..M {
            let bik = b[k][i];
            for r in 0..M {
                c[k][r] += a[i][r] * bik;
            }
        }
    }
}

/// A⁻¹ by Gauss–Jordan elimination with partial pivoting, in place (the
/// identity's columns replace the eliminated ones, M³ multiply-adds);
/// `None` on an exactly zero (or non-finite) pivot. The blocks are
/// equilibrated first, so the explicit inverse loses nothing that matters
/// against LU solves.
#[cfg(test)]
fn invert<const M: usize>(a: &Block<M>) -> Option<Block<M>> {
    let mut m = *a;
    invert_in_place(&mut m).then_some(m)
}

/// [`invert`] in place: `m` ← m⁻¹; false (and `m` meaningless) on an
/// exactly zero or non-finite pivot.
fn invert_in_place<const M: usize>(m: &mut Block<M>) -> bool {
    let mut swaps = [0usize; M];
    for k in 0..M {
        let mut p = k;
        let mut best = m[k][k].abs();
        for r in (k + 1)..M {
            if m[k][r].abs() > best {
                best = m[k][r].abs();
                p = r;
            }
        }
        if best == 0.0 || !best.is_finite() {
            return false;
        }
        swaps[k] = p;
        if p != k {
            for col in m.iter_mut() {
                col.swap(k, p);
            }
        }
        let scale = 1.0 / m[k][k];
        // Column k becomes the identity's column e_k, then row k is scaled
        // and column k eliminated from every other row (row k itself has a
        // zero factor, so the loops need no branch).
        let mut factor = m[k];
        factor[k] = 0.0;
        m[k] = [0.0; M];
        m[k][k] = 1.0;
        for col in m.iter_mut() {
            col[k] *= scale;
        }
        for col in m.iter_mut() {
            let t = col[k];
            for r in 0..M {
                col[r] -= factor[r] * t;
            }
        }
    }
    // The rows were swapped: (P A)⁻¹ P = A⁻¹, the columns in reverse order.
    for k in (0..M).rev() {
        if swaps[k] != k {
            m.swap(k, swaps[k]);
        }
    }
    true
}

/// The larger of two magnitudes, as a plain comparison (vectorises, unlike
/// `f64::max`; a NaN entry is skipped here and caught by the finiteness
/// check of the solution).
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}

#[inline(always)]
fn max3(a: f64, b: f64, c: f64) -> f64 {
    fmax(fmax(a, b), c)
}

/// The `j`-th block of `M` values of a vector.
#[inline(always)]
fn segment<const M: usize>(v: &[f64], j: usize) -> [f64; M] {
    let mut out = [0.0; M];
    out.copy_from_slice(&v[j * M..(j + 1) * M]);
    out
}

/// Iterates over the set bits of a column mask.
#[inline(always)]
fn columns(mask: u32) -> impl Iterator<Item = usize> {
    let mut m = mask;
    std::iter::from_fn(move || {
        (m != 0).then(|| {
            let c = m.trailing_zeros() as usize;
            m &= m - 1;
            c
        })
    })
}

/// C -= A B over the columns k of B in `b_cols` and the columns i of A in
/// `a_cols` (every other column of B, respectively of A, is zero).
#[inline(always)]
fn mat_mul_sub_sparse<const M: usize>(
    a: &Block<M>,
    a_cols: u32,
    b: &Block<M>,
    b_cols: u32,
    c: &mut Block<M>,
) {
    debug_assert!(a_cols <= all::<M>() && b_cols <= all::<M>());
    for k in columns(b_cols) {
        for i in columns(a_cols) {
            let bik = b[k][i];
            for r in 0..M {
                c[k][r] -= a[i][r] * bik;
            }
        }
    }
}

/// The mask of all M columns.
const fn all<const M: usize>() -> u32 {
    if M >= 32 { u32::MAX } else { (1u32 << M) - 1 }
}

impl<const M: usize> BlockBanded<M> {
    /// `n` block rows of `M` unknowns.
    pub fn new(n: usize) -> Self {
        assert!(M <= 32, "column masks hold 32 columns");
        let blocks = || vec![[[0.0; M]; M]; n];
        BlockBanded {
            n,
            lower2: blocks(),
            lower: blocks(),
            diag: blocks(),
            upper: blocks(),
            upper2: blocks(),
            lower2_cols: vec![0; n],
            upper2_cols: vec![0; n],
            x: blocks(),
            z: blocks(),
            row_scale_internal: vec![0.0; n * M],
            col_scale: vec![0.0; n * M],
            frozen: 0,
            factored: false,
            row_scale_physical: vec![0.0; n * M],
            work: vec![0.0; n * M],
        }
    }

    /// Clears the matrix for a new assembly (the rows that are not frozen).
    pub fn clear(&mut self) {
        let f = self.frozen;
        for b in self.lower[f..]
            .iter_mut()
            .chain(self.diag[f..].iter_mut())
            .chain(self.upper[f..].iter_mut())
        {
            *b = [[0.0; M]; M];
        }
        for (blocks, masks) in [
            (&mut self.lower2, &mut self.lower2_cols),
            (&mut self.upper2, &mut self.upper2_cols),
        ] {
            for (b, m) in blocks[f..].iter_mut().zip(masks[f..].iter_mut()) {
                for c in columns(*m) {
                    b[c] = [0.0; M];
                }
                *m = 0;
            }
        }
        if f == 0 {
            self.factored = false;
        }
    }

    /// Keeps the factors of physical block rows `from..n` for the following
    /// assemblies and solves, until [`BlockBanded::unfreeze`]: their
    /// entries are no longer assembled and the rows are not factored again;
    /// only rows `0..from` are. The solves then use the Jacobian of those
    /// rows as it was at the last full factorisation, an inexact Newton
    /// step that is exact where those rows are linear. Returns whether the
    /// rows were frozen: only the factors of a successful solve can be kept.
    pub fn freeze_rows_from(&mut self, from: usize) -> bool {
        if !self.factored || from >= self.n || self.frozen > 0 {
            return false;
        }
        self.frozen = self.n - from;
        true
    }

    /// Assemble and factor every row again from the next `clear` on.
    pub fn unfreeze(&mut self) {
        self.frozen = 0;
    }

    /// The first physical block row whose factors are kept, if any.
    pub fn frozen_from(&self) -> Option<usize> {
        (self.frozen > 0).then(|| self.n - self.frozen)
    }

    /// Row equilibration factors of the last solve (1 / largest entry).
    pub fn row_scale(&self) -> &[f64] {
        &self.row_scale_physical
    }

    /// Copies `v` (physical order) into `out` in internal (reversed) order of
    /// block rows, or back: the permutation is its own inverse.
    fn reverse_blocks(v: &[f64], out: &mut [f64]) {
        for (a, b) in v.chunks_exact(M).zip(out.chunks_exact_mut(M).rev()) {
            b.copy_from_slice(a);
        }
    }

    /// Number of non-zero columns in the blocks two rows off the diagonal.
    pub fn outer_columns(&self) -> usize {
        let count = |m: &[u32]| m.iter().map(|c| c.count_ones() as usize).sum::<usize>();
        count(&self.lower2_cols) + count(&self.upper2_cols)
    }

    /// y = J x with the matrix as assembled (call before `solve`).
    pub fn multiply(&self, x_physical: &[f64], y_physical: &mut [f64]) {
        let mut x = vec![0.0; x_physical.len()];
        Self::reverse_blocks(x_physical, &mut x);
        let mut y = vec![0.0; y_physical.len()];
        let part = |j: usize| segment::<M>(&x, j);
        for j in 0..self.n {
            let mut s = [0.0; M];
            mat_vec_add(&self.diag[j], &part(j), &mut s);
            if j > 0 {
                mat_vec_add(&self.lower[j], &part(j - 1), &mut s);
            }
            if j > 1 {
                mat_vec_add(&self.lower2[j], &part(j - 2), &mut s);
            }
            if j + 1 < self.n {
                mat_vec_add(&self.upper[j], &part(j + 1), &mut s);
            }
            if j + 2 < self.n {
                mat_vec_add(&self.upper2[j], &part(j + 2), &mut s);
            }
            y[j * M..(j + 1) * M].copy_from_slice(&s);
        }
        Self::reverse_blocks(&y, y_physical);
    }

    /// Scales every row by 1 / its largest entry, then every column. The
    /// column maxima of the row-scaled matrix are gathered while the rows
    /// are scaled (one pass over the band fewer than scaling first).
    ///
    /// With frozen rows only the rows after them are scaled; the columns
    /// the frozen factors reach (up to two block columns past them) keep
    /// their scale, the others get the maxima of the rows after the
    /// frozen ones (the only rows that reach them).
    fn equilibrate(&mut self) -> Result<(), LinearError> {
        let n = self.n;
        let f = self.frozen;
        // Block columns `keep..` are scaled afresh.
        let keep = if f == 0 { 0 } else { (f + 2).min(n) };
        // Column maxima, accumulated in `col_scale` and inverted at the end.
        self.col_scale[keep * M..].fill(0.0);
        let fold = |acc: &mut [f64], k: usize, c: usize, m: f64| {
            if k >= keep {
                acc[k * M + c] = fmax(acc[k * M + c], m);
            }
        };
        for j in f..n {
            // Local references to the row's blocks, so that the loops below
            // run over plain arrays (no bounds checks, vectorised).
            let (dj, lj, uj) = (&mut self.diag[j], &mut self.lower[j], &mut self.upper[j]);
            // Row maxima, elementwise over the columns of the row's blocks.
            let mut big = [0.0f64; M];
            for c in 0..M {
                for r in 0..M {
                    big[r] = max3(
                        big[r],
                        dj[c][r].abs(),
                        max3(0.0, lj[c][r].abs(), uj[c][r].abs()),
                    );
                }
            }
            for (block, mask) in [
                (&self.lower2[j], self.lower2_cols[j]),
                (&self.upper2[j], self.upper2_cols[j]),
            ] {
                for c in columns(mask) {
                    for r in 0..M {
                        big[r] = fmax(big[r], block[c][r].abs());
                    }
                }
            }
            if big.contains(&0.0) {
                return Err(LinearError::SingularBlock { block: n - 1 - j });
            }
            let mut s = [0.0f64; M];
            for r in 0..M {
                s[r] = 1.0 / big[r];
            }
            self.row_scale_internal[j * M..(j + 1) * M].copy_from_slice(&s);
            // Scale, and fold the scaled entries into the maxima of their
            // columns: L_j holds block column j-1, D_j j, U_j j+1.
            for c in 0..M {
                let (mut al, mut ad, mut au) = ([0.0f64; M], [0.0f64; M], [0.0f64; M]);
                for r in 0..M {
                    let d = dj[c][r] * s[r];
                    let l = lj[c][r] * s[r];
                    let u = uj[c][r] * s[r];
                    dj[c][r] = d;
                    lj[c][r] = l;
                    uj[c][r] = u;
                    ad[r] = d.abs();
                    al[r] = l.abs();
                    au[r] = u.abs();
                }
                let top = |a: &[f64; M]| a.iter().fold(0.0, |m, &v| fmax(m, v));
                let acc = &mut self.col_scale;
                fold(acc, j, c, top(&ad));
                if j > 0 {
                    fold(acc, j - 1, c, top(&al));
                }
                if j + 1 < n {
                    fold(acc, j + 1, c, top(&au));
                }
            }
            // L2_j holds block column j-2, U2_j j+2.
            for (blocks, mask, target) in [
                (&mut self.lower2, self.lower2_cols[j], j.checked_sub(2)),
                (
                    &mut self.upper2,
                    self.upper2_cols[j],
                    Some(j + 2).filter(|&k| k < n),
                ),
            ] {
                for c in columns(mask) {
                    let mut m = 0.0f64;
                    for r in 0..M {
                        let v = blocks[j][c][r] * s[r];
                        blocks[j][c][r] = v;
                        m = fmax(m, v.abs());
                    }
                    if let Some(k) = target {
                        fold(&mut self.col_scale, k, c, m);
                    }
                }
            }
        }
        for v in self.col_scale[keep * M..].iter_mut() {
            *v = if *v > 0.0 { 1.0 / *v } else { 1.0 };
        }
        // Column scaling, row by row: each block of row j by the scales of
        // the block column it holds.
        let cs = &self.col_scale;
        let scale = |block: &mut Block<M>, k: usize, cols: u32| {
            let s = &cs[k * M..(k + 1) * M];
            for c in columns(cols) {
                for r in 0..M {
                    block[c][r] *= s[c];
                }
            }
        };
        for j in f..n {
            scale(&mut self.diag[j], j, all::<M>());
            if j > 0 {
                scale(&mut self.lower[j], j - 1, all::<M>());
            }
            if j + 1 < n {
                scale(&mut self.upper[j], j + 1, all::<M>());
            }
            if j > 1 {
                scale(&mut self.lower2[j], j - 2, self.lower2_cols[j]);
            }
            if j + 2 < n {
                scale(&mut self.upper2[j], j + 2, self.upper2_cols[j]);
            }
        }
        Self::reverse_blocks(&self.row_scale_internal, &mut self.row_scale_physical);
        Ok(())
    }

    /// Factors the equilibrated band in place, row by row: eliminate
    /// L2_j with the normalised row j-2 ([I, X, Z]), then the reduced L'_j
    /// with row j-1, invert the reduced diagonal D'_j, and normalise:
    /// `diag[j]` ← D'_j⁻¹, X_j = D'_j⁻¹ U'_j, Z_j = D'_j⁻¹ U2_j.
    fn factor(&mut self) -> Result<(), LinearError> {
        let n = self.n;
        self.factored = false;
        for j in self.frozen..n {
            // The blocks are borrowed field by field (disjoint), not copied.
            if j > 1 && self.lower2_cols[j] != 0 {
                let (l2, cols) = (&self.lower2[j], self.lower2_cols[j]);
                let (xp, zp) = (&self.x[j - 2], &self.z[j - 2]);
                mat_mul_sub_sparse(l2, cols, xp, all::<M>(), &mut self.lower[j]);
                mat_mul_sub_sparse(l2, cols, zp, self.upper2_cols[j - 2], &mut self.diag[j]);
            }
            if j > 0 {
                let (l, xp, zp) = (&self.lower[j], &self.x[j - 1], &self.z[j - 1]);
                mat_mul_sub(l, xp, &mut self.diag[j]);
                if j + 1 < n {
                    mat_mul_sub_sparse(
                        l,
                        all::<M>(),
                        zp,
                        self.upper2_cols[j - 1],
                        &mut self.upper[j],
                    );
                }
            }
            if !invert_in_place(&mut self.diag[j]) {
                return Err(LinearError::SingularBlock { block: n - 1 - j });
            }
            if j + 1 < n {
                mat_mul_into(&self.diag[j], &self.upper[j], &mut self.x[j]);
            }
            for c in columns(self.upper2_cols[j]) {
                let mut col = [0.0; M];
                mat_vec_add(&self.diag[j], &self.upper2[j][c], &mut col);
                self.z[j][c] = col;
            }
        }
        self.factored = true;
        Ok(())
    }

    /// Applies the factored band: b ← T⁻¹ b.
    fn substitute(&self, b: &mut [f64]) {
        let n = self.n;
        let part = segment::<M>;
        for j in 0..n {
            let mut z = part(b, j);
            if j > 1 {
                let y2 = part(b, j - 2);
                for c in columns(self.lower2_cols[j]) {
                    for r in 0..M {
                        z[r] -= self.lower2[j][c][r] * y2[c];
                    }
                }
            }
            if j > 0 {
                mat_vec_sub(&self.lower[j], &part(b, j - 1), &mut z);
            }
            let mut y = [0.0; M];
            mat_vec_add(&self.diag[j], &z, &mut y);
            b[j * M..(j + 1) * M].copy_from_slice(&y);
        }
        for j in (0..n.saturating_sub(1)).rev() {
            let mut z = part(b, j);
            mat_vec_sub(&self.x[j], &part(b, j + 1), &mut z);
            if j + 2 < n {
                let x2 = part(b, j + 2);
                for c in columns(self.upper2_cols[j]) {
                    for r in 0..M {
                        z[r] -= self.z[j][c][r] * x2[c];
                    }
                }
            }
            b[j * M..(j + 1) * M].copy_from_slice(&z);
        }
    }

    /// Solves J x = b in place. Consumes the assembled matrix: assemble again
    /// before the next solve.
    pub fn solve(&mut self, b: &mut [f64]) -> Result<(), LinearError> {
        let mut w = std::mem::take(&mut self.work);
        Self::reverse_blocks(b, &mut w);
        let result = self.solve_internal(&mut w);
        Self::reverse_blocks(&w, b);
        self.work = w;
        result
    }

    /// Equilibrates and factors the assembled matrix for repeated solves
    /// with [`BlockBanded::apply`] (a preconditioner's use).
    pub fn factorise(&mut self) -> Result<(), LinearError> {
        self.equilibrate()?;
        self.factor()?;
        Ok(())
    }

    /// Solves with the factors of [`BlockBanded::factorise`], `b` in
    /// physical order; `work` is scratch of the same length.
    pub fn apply(&self, b: &mut [f64], work: &mut [f64]) {
        Self::reverse_blocks(b, work);
        for (bi, s) in work.iter_mut().zip(&self.row_scale_internal) {
            *bi *= s;
        }
        self.substitute(work);
        for (bi, s) in work.iter_mut().zip(&self.col_scale) {
            *bi *= s;
        }
        Self::reverse_blocks(work, b);
    }

    /// [`BlockBanded::solve`] in internal order.
    fn solve_internal(&mut self, b: &mut [f64]) -> Result<(), LinearError> {
        self.equilibrate()?;
        for (bi, s) in b.iter_mut().zip(&self.row_scale_internal) {
            *bi *= s;
        }
        self.factor()?;
        self.substitute(b);
        for (bi, s) in b.iter_mut().zip(&self.col_scale) {
            *bi *= s;
        }
        if b.iter().any(|v| !v.is_finite()) {
            return Err(LinearError::SingularBlock { block: self.n });
        }
        Ok(())
    }
}

impl<const M: usize> Sink for BlockBanded<M> {
    #[inline(always)]
    fn add(&mut self, row: usize, col: u32, value: f64) {
        let col = col as usize;
        // Internal (reversed) block rows and columns.
        let (br, bc) = (self.n - 1 - row / M, self.n - 1 - col / M);
        let (r, c) = (row % M, col % M);
        if br < self.frozen {
            return;
        }
        if bc == br {
            self.diag[br][c][r] += value;
        } else if bc + 1 == br {
            self.lower[br][c][r] += value;
        } else if bc == br + 1 {
            self.upper[br][c][r] += value;
        } else if bc + 2 == br {
            self.lower2[br][c][r] += value;
            self.lower2_cols[br] |= 1 << c;
        } else if bc == br + 2 {
            self.upper2[br][c][r] += value;
            self.upper2_cols[br] |= 1 << c;
        } else {
            panic!("BlockBanded: entry ({row}, {col}) lies beyond two block rows of the diagonal");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Largest entrywise difference.
    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max)
    }

    /// A badly scaled block-tridiagonal system with a zero diagonal entry in
    /// every block (a constraint row), solved to round-off.
    #[test]
    fn solves_badly_scaled_saddle_like_system() {
        const M: usize = 4;
        let n = 40;
        let mut a = BlockBanded::<M>::new(n);
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let scales = [1e11, 1e9, 1.0, 1e-3];
        for j in 0..n {
            for r in 0..M {
                for c in 0..M {
                    let row = j * M + r;
                    let s = scales[r];
                    let diag = if r == c && r != 2 { 4.0 } else { 0.0 };
                    if !(r == 2 && c == 2) {
                        a.add(row, (j * M + c) as u32, s * (rnd() + diag));
                    }
                    if j > 0 {
                        a.add(row, ((j - 1) * M + c) as u32, s * rnd() * 0.5);
                    }
                    if j + 1 < n {
                        a.add(row, ((j + 1) * M + c) as u32, s * rnd() * 0.5);
                    }
                }
            }
        }
        let x: Vec<f64> = (0..n * M).map(|k| (k as f64 * 0.37).sin()).collect();
        let mut b = vec![0.0; n * M];
        a.multiply(&x, &mut b);
        let mut sol = b.clone();
        a.solve(&mut sol).unwrap();
        let err = max_diff(&x, &sol);
        assert!(err < 1e-9, "max error {err:e}");
    }

    #[test]
    fn inverse_with_row_swaps() {
        // Small diagonal entries force a row swap at every step.
        let mut a = [[0.0f64; 5]; 5];
        for (c, col) in a.iter_mut().enumerate() {
            for (r, v) in col.iter_mut().enumerate() {
                *v = if r == c {
                    1e-3 * (r + 1) as f64
                } else {
                    ((3 * r + 7 * c) % 11) as f64 - 5.0
                };
            }
        }
        let inv = invert(&a).unwrap();
        for k in 0..5 {
            for r in 0..5 {
                let p: f64 = (0..5).map(|i| a[i][r] * inv[k][i]).sum();
                let want = if r == k { 1.0 } else { 0.0 };
                assert!((p - want).abs() < 1e-12, "(A A⁻¹)[{r}][{k}] = {p}");
            }
        }
        let mut zero_column = a;
        zero_column[2] = [0.0; 5];
        assert!(invert(&zero_column).is_none());
    }

    /// The entries (row, column, value) of a system with couplings two
    /// block rows away, with diagonal shift `shift`.
    fn banded_entries(shift: f64) -> Vec<(usize, u32, f64)> {
        const M: usize = 3;
        let n = 30;
        let mut e = Vec::new();
        for k in 0..n * M {
            e.push((k, k as u32, 4.0 + shift + (k % 5) as f64));
            if k + M < n * M {
                e.push((k, (k + M) as u32, -1.0));
                e.push((k + M, k as u32, -1.5 + 0.1 * shift));
            }
            // Two-row couplings in one column of the outer blocks.
            if k + 2 * M < n * M && k % M == 1 {
                e.push((k, (k + 2 * M) as u32, 0.7));
                e.push((k + 2 * M, (k + 1) as u32, -0.4 - 0.1 * shift));
            }
        }
        e
    }

    fn banded_system() -> (BlockBanded<3>, Vec<f64>) {
        let mut a = BlockBanded::<3>::new(30);
        for (r, c, v) in banded_entries(0.0) {
            a.add(r, c, v);
        }
        let x: Vec<f64> = (0..a.n * 3).map(|k| 1.0 + (k as f64).cos()).collect();
        (a, x)
    }

    /// With rows `from..` frozen, a solve after re-assembling a changed
    /// matrix solves the hybrid system: the new rows below `from`, the rows
    /// of the last full factorisation from `from` on.
    #[test]
    fn frozen_rows_keep_their_factors() {
        const M: usize = 3;
        let (mut a, x) = banded_system();
        let mut b = vec![0.0; x.len()];
        assert!(!a.freeze_rows_from(10), "nothing factored yet");
        a.multiply(&x, &mut b);
        a.solve(&mut b).unwrap();
        let from = 12;
        assert!(a.freeze_rows_from(from));
        assert_eq!(a.frozen_from(), Some(from));
        // Re-assemble a different matrix: the frozen rows drop their part.
        a.clear();
        for (r, c, v) in banded_entries(1.5) {
            a.add(r, c, v);
        }
        let rhs: Vec<f64> = (0..x.len()).map(|k| (0.3 * k as f64).sin()).collect();
        let mut sol = rhs.clone();
        a.solve(&mut sol).unwrap();
        // The hybrid matrix, assembled in full.
        let mut h = BlockBanded::<M>::new(30);
        for (r, c, v) in banded_entries(1.5) {
            if r / M < from {
                h.add(r, c, v);
            }
        }
        for (r, c, v) in banded_entries(0.0) {
            if r / M >= from {
                h.add(r, c, v);
            }
        }
        let mut back = vec![0.0; x.len()];
        h.multiply(&sol, &mut back);
        let err = max_diff(&back, &rhs);
        assert!(err < 1e-12, "hybrid residual {err:e}");
        // The new matrix itself is not what was solved.
        let mut new = BlockBanded::<M>::new(30);
        for (r, c, v) in banded_entries(1.5) {
            new.add(r, c, v);
        }
        new.multiply(&sol, &mut back);
        let off = max_diff(&back, &rhs);
        assert!(off > 1e-3, "frozen rows were re-factored ({off:e})");
        // Unfrozen, the next assembly is factored in full again.
        a.unfreeze();
        a.clear();
        for (r, c, v) in banded_entries(1.5) {
            a.add(r, c, v);
        }
        let mut full = rhs.clone();
        a.solve(&mut full).unwrap();
        new.multiply(&full, &mut back);
        let err = max_diff(&back, &rhs);
        assert!(err < 1e-12, "full residual {err:e}");
    }

    #[test]
    fn two_row_couplings_are_factored_exactly() {
        let (mut a, x) = banded_system();
        assert!(a.outer_columns() > 0);
        let mut b = vec![0.0; x.len()];
        a.multiply(&x, &mut b);
        a.solve(&mut b).unwrap();
        let err = max_diff(&x, &b);
        assert!(err < 1e-10, "max error {err:e}");
    }

    #[test]
    #[should_panic(expected = "beyond two block rows")]
    fn an_entry_beyond_the_band_is_refused() {
        let mut a = BlockBanded::<3>::new(10);
        a.add(0, 9, 1.0);
    }
}
