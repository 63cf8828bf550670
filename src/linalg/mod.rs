//! Linear solvers for the Newton systems.
//!
//! The physics is assembled once, on the 2-D staggered grid; only the linear
//! solver is specialised. A single periodic column gives a block-banded
//! Jacobian (blocks of the unknowns of one row of cells) solved in O(n) by
//! [`BlockBanded`]; any other grid goes to a general sparse LU
//! ([`SparseLu`], faer). Both equilibrate rows and columns first: the
//! Jacobian mixes drag (~1e9), frictional viscosity (~1e11) and unit-size
//! constraint rows.

pub mod block_banded;
pub mod sparse;

pub use block_banded::BlockBanded;
pub use sparse::{Method, SparseLu, SparseState, SparseStats};

use crate::solver::layout::NV;
use crate::solver::lin::Sink;

/// Why a linear solve failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinearError {
    #[error("singular Jacobian block at row {block}")]
    SingularBlock { block: usize },
    #[error("sparse LU failed: {0}")]
    Sparse(String),
}

/// The solver chosen for a grid.
pub enum LinearSolver {
    Column(Box<BlockBanded<NV>>),
    Sparse(Box<SparseLu>),
}

impl LinearSolver {
    /// Clears the matrix for a new assembly.
    pub fn clear(&mut self) {
        match self {
            LinearSolver::Column(s) => s.clear(),
            LinearSolver::Sparse(s) => s.clear(),
        }
    }

    /// The sparse solver's spell on kept factors ([`SparseLu::spell`]); none
    /// for a column.
    pub fn spell(&self) -> (usize, usize) {
        match self {
            LinearSolver::Column(_) => (0, 0),
            LinearSolver::Sparse(s) => s.spell(),
        }
    }

    /// Restores [`LinearSolver::spell`] (nothing for a column).
    pub fn set_spell(&mut self, spell: (usize, usize)) {
        if let LinearSolver::Sparse(s) = self {
            s.set_spell(spell);
        }
    }

    /// The sparse solver's state for a checkpoint ([`SparseState`]); none
    /// for a column, whose solves depend on the current matrix alone.
    pub fn sparse_state(&self) -> Option<SparseState> {
        match self {
            LinearSolver::Column(_) => None,
            LinearSolver::Sparse(s) => Some(s.state()),
        }
    }

    /// Restores [`LinearSolver::sparse_state`] into a solver that has not
    /// assembled yet.
    pub fn restore_sparse(&mut self, state: SparseState) -> Result<(), LinearError> {
        match self {
            LinearSolver::Column(_) => Err(LinearError::Sparse(
                "a sparse solver's state given to the column's solver".into(),
            )),
            LinearSolver::Sparse(s) => s.restore(state),
        }
    }

    /// Marks the start of a step ([`SparseLu::begin_step`]; nothing for a
    /// column).
    pub fn begin_step(&mut self) {
        if let LinearSolver::Sparse(s) = self {
            s.begin_step();
        }
    }

    /// Puts back what the abandoned step changed in a sparse solver's
    /// pattern and kept factors ([`SparseLu::abandon_step`]).
    pub fn abandon_step(&mut self) {
        if let LinearSolver::Sparse(s) = self {
            s.abandon_step();
        }
    }

    /// Ends a step that is not abandoned ([`SparseLu::end_step`]).
    pub fn end_step(&mut self) {
        if let LinearSolver::Sparse(s) = self {
            s.end_step();
        }
    }

    /// Solves J x = b in place.
    pub fn solve(&mut self, b: &mut [f64]) -> Result<(), LinearError> {
        match self {
            LinearSolver::Column(s) => s.solve(b),
            LinearSolver::Sparse(s) => s.solve(b),
        }
    }

    /// Keeps the factors of block rows `from..` of a column for the next
    /// solves ([`BlockBanded::freeze_rows_from`]); false (nothing kept) for
    /// a sparse system or when the last solve left no factors to keep.
    pub fn freeze_rows_from(&mut self, from: usize) -> bool {
        match self {
            LinearSolver::Column(s) => s.freeze_rows_from(from),
            LinearSolver::Sparse(_) => false,
        }
    }

    /// Assembles and factors every row again from the next `clear` on.
    pub fn unfreeze(&mut self) {
        if let LinearSolver::Column(s) = self {
            s.unfreeze();
        }
    }

    /// Work counters of the sparse solver (`None` for a column).
    pub fn sparse_stats(&self) -> Option<SparseStats> {
        match self {
            LinearSolver::Column(_) => None,
            LinearSolver::Sparse(s) => Some(s.stats),
        }
    }

    /// Row equilibration factors of the last solve.
    pub fn row_scale(&self) -> &[f64] {
        match self {
            LinearSolver::Column(s) => s.row_scale(),
            LinearSolver::Sparse(s) => s.row_scale(),
        }
    }

    /// Whether the solve is iterative: its solution meets the equations
    /// only to a tolerance.
    pub fn iterative(&self) -> bool {
        match self {
            LinearSolver::Column(_) => false,
            LinearSolver::Sparse(s) => s.iterative(),
        }
    }

    /// y = J x with the assembled (unscaled) matrix, for tests and checks.
    pub fn multiply(&self, x: &[f64], y: &mut [f64]) {
        match self {
            LinearSolver::Column(s) => s.multiply(x, y),
            LinearSolver::Sparse(s) => s.multiply(x, y),
        }
    }
}

impl Sink for LinearSolver {
    #[inline]
    fn add(&mut self, row: usize, col: u32, value: f64) {
        match self {
            LinearSolver::Column(s) => s.add(row, col, value),
            LinearSolver::Sparse(s) => s.add(row, col, value),
        }
    }
}
