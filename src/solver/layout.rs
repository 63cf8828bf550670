//! Where each unknown lives in the solution vector.
//!
//! Staggered (MAC) arrangement: φ, p, φ_pl and p_ss at cell centres; the
//! normal components of both phase velocities on the faces. Unknowns are
//! grouped in blocks of [`Layout::nv`], one block per cell (i, j, k):
//!
//! | slot | unknown | location |
//! |---|---|---|
//! | 0 `PHI`    | φ      | cell (i, j, k) |
//! | 1 `P`      | p      | cell (i, j, k) |
//! | 2 `PHI_PL` | φ_pl   | cell (i, j, k) |
//! | 3 `P_SS`   | p_ss   | cell (i, j, k) |
//! | 4 `US`, 5 `UF` | u^s_x, u^f_x | x-face (i-½, j, k), the cell's left face |
//! | 6 `VS`, 7 `VF` | u^s_y, u^f_y | y-face (i, j+½, k), the cell's top face  |
//! | 8 `WS`, 9 `WF` | u^s_z, u^f_z | z-face (i, j, k-½), the cell's back face (3-D only) |
//!
//! On a flat z (one periodic cell: the column and the 2-D box) nothing
//! varies along z, the span-wise velocities are identically zero and are
//! not unknowns: blocks hold [`NV`] = 8 slots. A 3-D grid has [`NV_3D`] = 10.
//!
//! Blocks are ordered row by row (j outer), then by z-layer k, then by x:
//! block (j nz + k) nx + i. The cells of a row are the row's *columns*,
//! c = k nx + i, and a single column gives a block-tridiagonal Jacobian.
//! Slots that sit on a wall (the left face of column 0 when x has walls,
//! the back face of layer 0 when z has walls, the top face of row ny-1)
//! are dummies fixed to zero; the right and front walls and the bottom
//! wall hold no slot.

use crate::mesh::Grid;

/// Unknowns per block on a flat z.
pub const NV: usize = 8;
/// Unknowns per block of a 3-D grid.
pub const NV_3D: usize = 10;
pub const PHI: usize = 0;
pub const P: usize = 1;
pub const PHI_PL: usize = 2;
pub const P_SS: usize = 3;
pub const US: usize = 4;
pub const UF: usize = 5;
pub const VS: usize = 6;
pub const VF: usize = 7;
pub const WS: usize = 8;
pub const WF: usize = 9;

/// Printable names of the slots.
pub const NAMES: [&str; NV_3D] = [
    "phi", "p", "phi_pl", "p_ss", "us_x", "uf_x", "us_y", "uf_y", "us_z", "uf_z",
];

/// A cell as messages name it: (i, j) on a flat z, (i, j, k) on a 3-D grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CellName {
    pub i: usize,
    pub j: usize,
    /// The z-layer, on a 3-D grid only.
    pub k: Option<usize>,
}

impl std::fmt::Display for CellName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.k {
            Some(k) => write!(f, "({}, {}, {k})", self.i, self.j),
            None => write!(f, "({}, {})", self.i, self.j),
        }
    }
}

/// Index arithmetic for a grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub nx: usize,
    pub ny: usize,
    pub nz: usize,
    pub periodic_x: bool,
    pub periodic_z: bool,
    /// Unknowns per block: [`NV`], or [`NV_3D`] on a 3-D grid.
    pub nv: usize,
    /// Unknowns per row of cells, nx nz nv.
    row: usize,
}

impl Layout {
    pub fn new(grid: &Grid) -> Layout {
        Layout {
            nx: grid.nx(),
            ny: grid.ny(),
            nz: grid.nz(),
            periodic_x: grid.x.periodic(),
            periodic_z: grid.z.periodic(),
            nv: if grid.is_flat_z() { NV } else { NV_3D },
            row: 0,
        }
        .with_row()
    }

    fn with_row(mut self) -> Layout {
        self.row = self.columns() * self.nv;
        self
    }

    /// Cells (columns) per row: nx nz.
    #[inline]
    pub fn columns(&self) -> usize {
        self.nx * self.nz
    }

    /// Length of the solution vector.
    pub fn len(&self) -> usize {
        self.row * self.ny
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Block of column c of row j.
    #[inline]
    pub fn block(&self, c: usize, j: usize) -> usize {
        j * self.columns() + c
    }

    /// Index of slot `var` of column c in row j (on a flat z, c = i).
    #[inline]
    pub fn idx(&self, c: usize, j: usize, var: usize) -> usize {
        j * self.row + c * self.nv + var
    }

    /// Index of slot `var` of cell (i, j, k).
    #[inline]
    pub fn idx_at(&self, (i, j, k): (usize, usize, usize), var: usize) -> usize {
        self.idx(k * self.nx + i, j, var)
    }

    /// Whether slot `var` of column c in row j is a wall dummy.
    pub fn is_dummy(&self, c: usize, j: usize, var: usize) -> bool {
        let (i, k) = (c % self.nx, c / self.nx);
        match var {
            US | UF => i == 0 && !self.periodic_x,
            VS | VF => j + 1 == self.ny,
            WS | WF => k == 0 && !self.periodic_z,
            _ => false,
        }
    }

    /// (column, row, var) of a vector index.
    pub fn locate(&self, k: usize) -> (usize, usize, usize) {
        let b = k / self.nv;
        (b % self.columns(), b / self.columns(), k % self.nv)
    }

    /// The cell (i, j, k) of column c in row j.
    pub fn cell(&self, c: usize, j: usize) -> (usize, usize, usize) {
        (c % self.nx, j, c / self.nx)
    }

    /// The cell that holds vector index `index`, as messages name it, and
    /// the slot.
    pub fn name(&self, index: usize) -> (CellName, usize) {
        let (c, j, var) = self.locate(index);
        let (i, j, k) = self.cell(c, j);
        let k = (self.nv == NV_3D).then_some(k);
        (CellName { i, j, k }, var)
    }

    /// Slots of the velocities of a block: x and y, and z on a 3-D grid.
    pub fn velocity_slots(&self) -> &'static [usize] {
        if self.nv == NV {
            &[US, UF, VS, VF]
        } else {
            &[US, UF, VS, VF, WS, WF]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(nz: usize, nv: usize) -> Layout {
        Layout {
            nx: 3,
            ny: 4,
            nz,
            periodic_x: false,
            periodic_z: true,
            nv,
            row: 0,
        }
        .with_row()
    }

    #[test]
    fn messages_name_a_cell_by_its_three_indices_on_a_3d_grid() {
        // Row j = 3, layer 1, x-index 2: column c = 1 · 3 + 2.
        let l = layout(2, NV_3D);
        let (cell, var) = l.name(l.idx(5, 3, P_SS));
        let expected = CellName {
            i: 2,
            j: 3,
            k: Some(1),
        };
        assert_eq!((cell, var), (expected, P_SS));
        assert_eq!(cell.to_string(), "(2, 3, 1)");
        // On a flat z the column is the x-index, and the name has two.
        let l = layout(1, NV);
        let (cell, var) = l.name(l.idx(2, 3, US));
        assert_eq!((cell.to_string(), var), ("(2, 3)".to_string(), US));
    }
}
