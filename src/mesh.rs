//! Structured rectilinear grid: one type for the 1-D column, the 2-D box and
//! a 3-D box.
//!
//! Each axis is described by its face coordinates, so stretched grids need no
//! special case: every operator is written in finite-volume form with cell
//! widths and centre distances. x is down-slope, y bed-normal (up), z
//! span-wise. In the column and the 2-D box z is flat: one periodic cell of
//! unit width, so volumes are per unit span. The 1-D avalanche column is
//! this grid with one periodic cell in x.

/// One coordinate axis: cells between consecutive faces.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    faces: Vec<f64>,
    centres: Vec<f64>,
    widths: Vec<f64>,
    periodic: bool,
    /// Per face 0..=n: neighbours, centre distance and interpolation
    /// weights, tabulated once (they are looked up in every assembly).
    table: Vec<FaceGeometry>,
}

/// What the operators need to know about one face of an axis.
#[derive(Clone, Copy, Debug, PartialEq)]
struct FaceGeometry {
    neighbours: (Option<usize>, Option<usize>),
    centre_distance: f64,
    interp_weights: (f64, f64),
}

impl Axis {
    /// The flat span-wise axis of the 1-D and 2-D grids: one periodic cell
    /// of unit width.
    pub fn flat() -> Axis {
        Axis::uniform(1, 1.0, true)
    }

    /// `n` equal cells over `[0, length]`.
    pub fn uniform(n: usize, length: f64, periodic: bool) -> Axis {
        Axis::graded(n, length, 1.0, periodic)
    }

    /// `n` cells over `[0, length]` in geometric progression, the last cell
    /// `ratio` times the first (OpenFOAM's simpleGrading). `ratio = 1` is uniform.
    pub fn graded(n: usize, length: f64, ratio: f64, periodic: bool) -> Axis {
        assert!(n > 0 && length > 0.0 && ratio > 0.0);
        // Geometric widths q^k, q = ratio^(1/(n-1)); a ratio within round-off
        // of 1 gives q = 1 (uniform). Faces are the normalised partial sums,
        // so they increase strictly and end exactly at `length`.
        let q = if n == 1 {
            1.0
        } else {
            ratio.powf(1.0 / (n as f64 - 1.0))
        };
        let mut sums = Vec::with_capacity(n + 1);
        sums.push(0.0);
        let mut acc = 0.0;
        for k in 0..n {
            acc += q.powi(k as i32);
            sums.push(acc);
        }
        let mut faces: Vec<f64> = sums.iter().map(|s| length * s / acc).collect();
        faces[n] = length;
        Axis::from_faces(faces, periodic)
    }

    /// `n` cells over `[0, length]`, fine at both ends and coarse in the
    /// middle: widths in geometric progression with the distance to the
    /// nearer end, the middle cell `ratio` times the end ones (a box with
    /// walls at both ends). `ratio = 1` is uniform; the axis is symmetric.
    pub fn graded_both_ends(n: usize, length: f64, ratio: f64, periodic: bool) -> Axis {
        assert!(n > 0 && length > 0.0 && ratio > 0.0);
        let depth = |k: usize| k.min(n - 1 - k);
        let deepest = depth(n / 2);
        let q = if deepest == 0 {
            1.0
        } else {
            ratio.powf(1.0 / deepest as f64)
        };
        let widths: Vec<f64> = (0..n).map(|k| q.powi(depth(k) as i32)).collect();
        let total: f64 = widths.iter().sum();
        let mut faces = Vec::with_capacity(n + 1);
        faces.push(0.0);
        let mut acc = 0.0;
        for w in &widths {
            acc += w;
            faces.push(length * acc / total);
        }
        faces[n] = length;
        Axis::from_faces(faces, periodic)
    }

    /// `n` cells over `[0, length]`: `n_fine` equal cells over
    /// `[0, fine]` (the bed), then the other `n - n_fine` growing
    /// geometrically by [`Axis::stretch`] per cell up to `length`, the
    /// first of them `stretch` times a fine cell. `None` when the cells above
    /// the layer cannot grow (they would have to be finer than its cells).
    pub fn fine_layer(n: usize, length: f64, n_fine: usize, fine: f64) -> Option<Axis> {
        assert!(0 < n_fine && n_fine < n && 0.0 < fine && fine < length);
        let q = Axis::stretch(n - n_fine, length - fine, fine / n_fine as f64)?;
        let dy = fine / n_fine as f64;
        let mut faces: Vec<f64> = (0..=n_fine)
            .map(|k| fine * k as f64 / n_fine as f64)
            .collect();
        faces[n_fine] = fine;
        let mut w = dy;
        for _ in n_fine..n {
            w *= q;
            let last = faces[faces.len() - 1];
            faces.push(last + w);
        }
        // The partial sums end at `length` to round-off; pin the end.
        faces[n] = length;
        Some(Axis::from_faces(faces, false))
    }

    /// The growth factor q ≥ 1 of `m` cells of widths w q, w q², … w q^m
    /// that fill `span`; `None` if `m` cells of width `w` already overfill it.
    pub fn stretch(m: usize, span: f64, w: f64) -> Option<f64> {
        // w (q + q² + … + q^m) = w q (q^m - 1)/(q - 1), written with
        // ln_1p/exp_m1 to stay exact as q → 1.
        let filled = |q: f64| {
            let d = q - 1.0;
            if d == 0.0 {
                w * m as f64
            } else {
                w * q * (m as f64 * d.ln_1p()).exp_m1() / d
            }
        };
        if filled(1.0) > span {
            return None;
        }
        // filled(q) increases with q: bisection on [1, hi].
        let (mut lo, mut hi) = (1.0, 2.0);
        while filled(hi) < span {
            hi *= 2.0;
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if filled(mid) < span {
                lo = mid;
            } else {
                hi = mid;
            }
            if hi - lo <= 1e-15 * hi {
                break;
            }
        }
        Some(0.5 * (lo + hi))
    }

    /// An axis from increasing face coordinates.
    pub fn from_faces(faces: Vec<f64>, periodic: bool) -> Axis {
        assert!(faces.len() >= 2);
        assert!(faces.windows(2).all(|w| w[1] > w[0]), "faces must increase");
        let centres = faces.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
        let widths = faces.windows(2).map(|w| w[1] - w[0]).collect();
        let mut axis = Axis {
            faces,
            centres,
            widths,
            periodic,
            table: Vec::new(),
        };
        axis.table = (0..=axis.n())
            .map(|f| FaceGeometry {
                neighbours: axis.compute_neighbours(f),
                centre_distance: axis.compute_centre_distance(f),
                interp_weights: axis.compute_interp_weights(f),
            })
            .collect();
        axis
    }

    /// Number of cells.
    pub fn n(&self) -> usize {
        self.widths.len()
    }

    pub fn periodic(&self) -> bool {
        self.periodic
    }

    pub fn length(&self) -> f64 {
        self.faces[self.n()] - self.faces[0]
    }

    pub fn face(&self, f: usize) -> f64 {
        self.faces[f]
    }

    pub fn faces(&self) -> &[f64] {
        &self.faces
    }

    pub fn centre(&self, c: usize) -> f64 {
        self.centres[c]
    }

    pub fn width(&self, c: usize) -> f64 {
        self.widths[c]
    }

    /// Whether face `f` (0..=n) is a wall.
    pub fn is_wall(&self, f: usize) -> bool {
        !self.periodic && (f == 0 || f == self.n())
    }

    /// The cells on either side of face `f`: (below, above), `None` at a wall.
    #[inline]
    pub fn neighbours(&self, f: usize) -> (Option<usize>, Option<usize>) {
        self.table[f].neighbours
    }

    /// Distance between the centres on either side of face `f`; at a wall the
    /// distance from the wall to the adjacent centre.
    #[inline]
    pub fn centre_distance(&self, f: usize) -> f64 {
        self.table[f].centre_distance
    }

    /// Linear-interpolation weights (w_below, w_above) at face `f`, summing to
    /// one; a wall takes the adjacent cell's value (zero normal gradient).
    #[inline]
    pub fn interp_weights(&self, f: usize) -> (f64, f64) {
        self.table[f].interp_weights
    }

    fn compute_neighbours(&self, f: usize) -> (Option<usize>, Option<usize>) {
        let n = self.n();
        if self.periodic {
            let f = f % n;
            (Some((f + n - 1) % n), Some(f))
        } else {
            let lo = if f == 0 { None } else { Some(f - 1) };
            let hi = if f == n { None } else { Some(f) };
            (lo, hi)
        }
    }

    fn compute_centre_distance(&self, f: usize) -> f64 {
        let n = self.n();
        match self.compute_neighbours(f) {
            (Some(lo), Some(hi)) => {
                if self.periodic && f.is_multiple_of(n) {
                    self.widths[lo] / 2.0 + self.widths[hi] / 2.0
                } else {
                    self.centres[hi] - self.centres[lo]
                }
            }
            (None, Some(hi)) => self.widths[hi] / 2.0,
            (Some(lo), None) => self.widths[lo] / 2.0,
            (None, None) => unreachable!("an axis has at least one cell"),
        }
    }

    fn compute_interp_weights(&self, f: usize) -> (f64, f64) {
        match self.compute_neighbours(f) {
            (Some(lo), Some(hi)) => {
                let a = self.widths[lo] / 2.0;
                let b = self.widths[hi] / 2.0;
                (b / (a + b), a / (a + b))
            }
            (None, Some(_)) => (0.0, 1.0),
            (Some(_), None) => (1.0, 0.0),
            (None, None) => unreachable!(),
        }
    }

    /// Number of distinct faces: n on a periodic axis (face n is face 0),
    /// n + 1 on a walled one.
    pub fn face_count(&self) -> usize {
        if self.periodic {
            self.n()
        } else {
            self.n() + 1
        }
    }
}

/// The grid: x (down-slope), y (bed-normal) and z (span-wise) axes.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub x: Axis,
    pub y: Axis,
    pub z: Axis,
}

impl Grid {
    /// The 2-D grid on axes `x` and `y`, z flat ([`Axis::flat`]).
    pub fn plane(x: Axis, y: Axis) -> Grid {
        Grid::solid(x, y, Axis::flat())
    }

    /// The 3-D grid on axes `x`, `y` and `z`.
    pub fn solid(x: Axis, y: Axis, z: Axis) -> Grid {
        Grid { x, y, z }
    }

    /// The 1-D avalanche column: one periodic cell of width `width` in x and
    /// `ny` cells over `height` in y, graded by `ratio` (top / bottom cell).
    pub fn column(ny: usize, height: f64, ratio: f64, width: f64) -> Grid {
        Grid::column_on(Axis::graded(ny, height, ratio, false), width)
    }

    /// The 1-D avalanche column on the y axis `y`.
    pub fn column_on(y: Axis, width: f64) -> Grid {
        Grid::plane(Axis::uniform(1, width, true), y)
    }

    /// The single periodic column with the y axis of this grid.
    pub fn column_of(&self, width: f64) -> Grid {
        Grid::column_on(self.y.clone(), width)
    }

    pub fn nx(&self) -> usize {
        self.x.n()
    }

    pub fn ny(&self) -> usize {
        self.y.n()
    }

    pub fn nz(&self) -> usize {
        self.z.n()
    }

    pub fn cells(&self) -> usize {
        self.nx() * self.ny() * self.nz()
    }

    /// Whether z is flat: one periodic cell, so nothing varies along it and
    /// the span-wise velocities are not unknowns (the 1-D and 2-D grids).
    pub fn is_flat_z(&self) -> bool {
        self.nz() == 1 && self.z.periodic()
    }

    /// Whether the grid is a single periodic column (the 1-D case).
    pub fn is_column(&self) -> bool {
        self.nx() == 1 && self.x.periodic()
    }

    /// Volume of cell (i, j) of the first z-layer: per unit span [m^2] on
    /// a flat z.
    pub fn volume(&self, i: usize, j: usize) -> f64 {
        self.volume_at(i, j, 0)
    }

    /// Volume of cell (i, j, k) [m^3; m^2 per unit span on a flat z].
    pub fn volume_at(&self, i: usize, j: usize, k: usize) -> f64 {
        self.x.width(i) * self.y.width(j) * self.z.width(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn graded_axis_spans_and_grades() {
        let a = Axis::graded(50, 0.03, 4.0, false);
        assert!((a.length() - 0.03).abs() < 1e-15);
        let r = a.width(49) / a.width(0);
        assert!((r - 4.0).abs() < 1e-9, "{r}");
        let total: f64 = (0..50).map(|c| a.width(c)).sum();
        assert!((total - 0.03).abs() < 1e-15);
    }

    #[test]
    fn a_fine_layer_is_uniform_and_the_cells_above_it_grow_smoothly() {
        let a = Axis::fine_layer(50, 0.07, 30, 0.008).unwrap();
        assert_eq!(
            (a.n(), a.face(0), a.face(30), a.face(50)),
            (50, 0.0, 0.008, 0.07)
        );
        for c in 0..30 {
            assert!((a.width(c) - 0.008 / 30.0).abs() < 1e-15);
        }
        let q = a.width(31) / a.width(30);
        assert!(q > 1.0 && (a.width(30) / a.width(29) - q).abs() < 1e-9);
        for c in 31..50 {
            assert!((a.width(c) / a.width(c - 1) - q).abs() < 1e-9, "cell {c}");
        }
        // Too many cells above the layer to grow.
        assert!(Axis::fine_layer(500, 0.07, 30, 0.008).is_none());
    }

    #[test]
    fn an_axis_graded_at_both_ends_is_symmetric() {
        for (n, ratio) in [(9, 4.0), (10, 4.0), (2, 3.0), (1, 2.0)] {
            let a = Axis::graded_both_ends(n, 1.0, ratio, false);
            assert!((a.length() - 1.0).abs() < 1e-15);
            for k in 0..n {
                let (w, m) = (a.width(k), a.width(n - 1 - k));
                assert!((w - m).abs() < 1e-14, "{n} {k}: {w} {m}");
            }
            if n > 2 {
                let r = a.width(n / 2) / a.width(0);
                assert!((r - ratio).abs() < 1e-9, "{n}: {r}");
            }
        }
    }

    #[test]
    fn periodic_single_cell_is_its_own_neighbour() {
        let a = Axis::uniform(1, 1e-3, true);
        assert_eq!(a.neighbours(0), (Some(0), Some(0)));
        assert_eq!(a.neighbours(1), (Some(0), Some(0)));
        assert!((a.centre_distance(0) - 1e-3).abs() < 1e-18);
        assert_eq!(a.interp_weights(0), (0.5, 0.5));
        assert_eq!(a.face_count(), 1);
    }

    #[test]
    fn walls_and_distances() {
        let a = Axis::uniform(4, 1.0, false);
        assert!(a.is_wall(0) && a.is_wall(4) && !a.is_wall(2));
        assert_eq!(a.neighbours(0), (None, Some(0)));
        assert!((a.centre_distance(0) - 0.125).abs() < 1e-15);
        assert!((a.centre_distance(2) - 0.25).abs() < 1e-15);
        let (wl, wh) = a.interp_weights(2);
        assert!((wl - 0.5).abs() < 1e-15 && (wh - 0.5).abs() < 1e-15);
    }

    #[test]
    fn interpolation_is_exact_for_linear_fields_on_stretched_axes() {
        let a = Axis::graded(10, 1.0, 3.0, false);
        for f in 1..10 {
            let (wl, wh) = a.interp_weights(f);
            let v = wl * a.centre(f - 1) + wh * a.centre(f);
            assert!((v - a.face(f)).abs() < 1e-14);
        }
    }
}
