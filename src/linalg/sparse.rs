//! General sparse LU (faer) for grids that are not a single column.
//!
//! The Jacobian is collected as triplets, equilibrated by rows and columns,
//! and factored with faer's sparse LU with partial pivoting.

use super::LinearError;
use crate::solver::lin::Sink;
use faer::prelude::Solve;
use faer::sparse::{SparseColMat, Triplet};

pub struct SparseLu {
    n: usize,
    triplets: Vec<Triplet<usize, usize, f64>>,
    row_scale: Vec<f64>,
    col_scale: Vec<f64>,
}

impl SparseLu {
    pub fn new(n: usize) -> SparseLu {
        SparseLu {
            n,
            triplets: Vec::new(),
            row_scale: vec![0.0; n],
            col_scale: vec![0.0; n],
        }
    }

    /// Row equilibration factors of the last solve.
    pub fn row_scale(&self) -> &[f64] {
        &self.row_scale
    }

    pub fn clear(&mut self) {
        self.triplets.clear();
    }

    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        for t in &self.triplets {
            y[t.row] += t.val * x[t.col];
        }
    }

    pub fn solve(&mut self, b: &mut [f64]) -> Result<(), LinearError> {
        self.row_scale.fill(0.0);
        for t in &self.triplets {
            self.row_scale[t.row] = self.row_scale[t.row].max(t.val.abs());
        }
        if let Some(r) = self.row_scale.iter().position(|&v| v == 0.0) {
            return Err(LinearError::Sparse(format!("empty row {r}")));
        }
        for s in &mut self.row_scale {
            *s = 1.0 / *s;
        }
        self.col_scale.fill(0.0);
        for t in &self.triplets {
            let v = (t.val * self.row_scale[t.row]).abs();
            self.col_scale[t.col] = self.col_scale[t.col].max(v);
        }
        for s in &mut self.col_scale {
            *s = if *s > 0.0 { 1.0 / *s } else { 1.0 };
        }
        let scaled: Vec<_> = self
            .triplets
            .iter()
            .map(|t| {
                Triplet::new(
                    t.row,
                    t.col,
                    t.val * self.row_scale[t.row] * self.col_scale[t.col],
                )
            })
            .collect();
        let mat = SparseColMat::<usize, f64>::try_new_from_triplets(self.n, self.n, &scaled)
            .map_err(|e| LinearError::Sparse(format!("{e:?}")))?;
        let lu = mat
            .sp_lu()
            .map_err(|e| LinearError::Sparse(format!("{e:?}")))?;
        for (bi, s) in b.iter_mut().zip(&self.row_scale) {
            *bi *= s;
        }
        lu.solve_in_place(faer::ColMut::from_slice_mut(b));
        for (bi, s) in b.iter_mut().zip(&self.col_scale) {
            *bi *= s;
        }
        if b.iter().any(|v| !v.is_finite()) {
            return Err(LinearError::Sparse("non-finite solution".into()));
        }
        Ok(())
    }
}

impl Sink for SparseLu {
    #[inline]
    fn add(&mut self, row: usize, col: u32, value: f64) {
        self.triplets.push(Triplet::new(row, col as usize, value));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_small_system() {
        let mut a = SparseLu::new(3);
        for (r, c, v) in [
            (0, 1, 2.0),
            (1, 0, 1e9),
            (1, 1, 1.0),
            (2, 2, 1e-4),
            (2, 0, 3.0),
            (0, 0, 0.0),
        ] {
            a.add(r, c, v);
        }
        let x = [1.0, 2.0, 3.0];
        let mut b = [0.0; 3];
        a.multiply(&x, &mut b);
        a.solve(&mut b).unwrap();
        for k in 0..3 {
            assert!((b[k] - x[k]).abs() < 1e-9 * x[k].abs().max(1.0), "{b:?}");
        }
    }
}
