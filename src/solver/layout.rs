//! Where each unknown lives in the solution vector.
//!
//! Staggered (MAC) arrangement: φ, p, φ_pl and p_ss at cell centres; the
//! normal components of both phase velocities on the faces. Unknowns are
//! grouped in blocks of [`NV`], one block per cell (i, j):
//!
//! | slot | unknown | location |
//! |---|---|---|
//! | 0 `PHI`    | φ      | cell (i, j) |
//! | 1 `P`      | p      | cell (i, j) |
//! | 2 `PHI_PL` | φ_pl   | cell (i, j) |
//! | 3 `P_SS`   | p_ss   | cell (i, j) |
//! | 4 `US`, 5 `UF` | u^s_x, u^f_x | x-face (i-½, j), the cell's left face |
//! | 6 `VS`, 7 `VF` | u^s_y, u^f_y | y-face (i, j+½), the cell's top face  |
//!
//! Blocks are ordered row by row (j outer), so a single column gives a
//! block-tridiagonal Jacobian. Slots that sit on a wall (the left face of
//! column 0 when x has walls; the top face of row ny-1) are dummies fixed to
//! zero; the right wall in x and the bottom wall in y hold no slot.

use crate::mesh::Grid;

/// Unknowns per block.
pub const NV: usize = 8;
pub const PHI: usize = 0;
pub const P: usize = 1;
pub const PHI_PL: usize = 2;
pub const P_SS: usize = 3;
pub const US: usize = 4;
pub const UF: usize = 5;
pub const VS: usize = 6;
pub const VF: usize = 7;

/// Printable names of the slots.
pub const NAMES: [&str; NV] = ["phi", "p", "phi_pl", "p_ss", "us_x", "uf_x", "us_y", "uf_y"];

/// Index arithmetic for a grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub nx: usize,
    pub ny: usize,
    pub periodic_x: bool,
}

impl Layout {
    pub fn new(grid: &Grid) -> Layout {
        Layout {
            nx: grid.nx(),
            ny: grid.ny(),
            periodic_x: grid.x.periodic(),
        }
    }

    /// Length of the solution vector.
    pub fn len(&self) -> usize {
        self.nx * self.ny * NV
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    pub fn block(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    /// Index of slot `var` of cell (i, j).
    #[inline]
    pub fn idx(&self, i: usize, j: usize, var: usize) -> usize {
        self.block(i, j) * NV + var
    }

    /// Whether slot `var` of cell (i, j) is a wall dummy.
    pub fn is_dummy(&self, i: usize, j: usize, var: usize) -> bool {
        match var {
            US | UF => i == 0 && !self.periodic_x,
            VS | VF => j + 1 == self.ny,
            _ => false,
        }
    }

    /// (i, j, var) of a vector index.
    pub fn locate(&self, k: usize) -> (usize, usize, usize) {
        let b = k / NV;
        (b % self.nx, b / self.nx, k % NV)
    }
}
