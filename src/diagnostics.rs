//! What a run reports, computed once per output time from the solver's own
//! state and operators, for any x-column of the grid (docs/MODEL.md §7,
//! docs/OUTPUTS.md).
//!
//! The bed surface is where φ, interpolated linearly between cell centres,
//! falls to half of the column's largest φ (searching from the top): it
//! exists for any bed, dense or dilated, and moves continuously. The
//! surface velocity is the bed's at that height: that of the bed's top cell
//! (the highest with φ at least half the largest), the bed's velocity
//! profile being flat above the centre of that cell, as at a stress-free
//! surface; a partly filled cell above it may creep faster, but it is not
//! the bed. The paper's definition (the highest cell with φ > φ_top = 0.55) and SedFoam's
//! script's (the lowest cell with φ < 0.54) are reported beside it; they
//! find no cell when a bed dilates below their threshold, and are then
//! empty. The strain rate and particle pressure are those of
//! [`Discretisation::cell_fields`], the residual's own operators.

use serde::{Deserialize, Serialize};

use crate::closures::Closures;
use crate::mesh::{Axis, Grid};
use crate::solver::discretisation::{CellFields, Discretisation};
use crate::solver::layout::{Layout, P, P_SS, PHI, PHI_PL, UF, US, VF, VS};

/// SedFoam's surface-velocity definition: the lowest cell with φ below this.
pub const SEDFOAM_SURFACE_PHI: f64 = 0.54;
/// SedFoam's basal-pressure probe: this cell row (the 5th).
pub const SEDFOAM_BASAL_CELL: usize = 4;

/// Scales of docs/MODEL.md §7: t* = t / time, v* = v / velocity, p* = p / pressure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scales {
    /// sqrt(d/|g|) \[s\].
    pub time: f64,
    /// sqrt(|g| d) \[m/s\].
    pub velocity: f64,
    /// ρf |g| h0 \[Pa\].
    pub pressure: f64,
}

/// One row of the time series (docs/OUTPUTS.md). `None` where a definition
/// finds no cell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time after the tilt \[s\].
    pub t: f64,
    pub t_star: f64,
    /// Bed surface: φ falls to half the column's largest φ \[m\].
    pub h_bed: Option<f64>,
    /// u^s_x of the bed at `h_bed`: of its top cell (the highest with φ at
    /// least half the column's largest), whose centre is within a cell
    /// below h_bed \[m/s\].
    pub u_surf: Option<f64>,
    pub u_surf_star: Option<f64>,
    /// Mean φ over [0, h_bed].
    pub phi_mean: Option<f64>,
    /// η_f ∫‖D^s‖ dy / ∫P dy over [0, h_bed].
    pub iv_mean: Option<f64>,
    /// The column's largest φ.
    pub phi_max: f64,
    /// p of the bottom cell \[Pa\].
    pub p_bottom: f64,
    pub p_bottom_star: f64,
    /// p of the 5th cell (SedFoam's probe) \[Pa\].
    pub p_bottom_cell5: f64,
    /// Top face of the highest cell with φ > φ_top (the paper's h) \[m\].
    pub h_bed_paper: Option<f64>,
    /// u^s_x of that cell \[m/s\].
    pub u_surf_paper: Option<f64>,
    /// u^s_x of the lowest cell with φ < 0.54 (SedFoam's script) \[m/s\].
    pub u_surf_sedfoam: Option<f64>,
    /// ∫φ dV / L, grains per unit bed area over the whole grid \[m\].
    pub grain_volume: f64,
    /// Size of the step that spans this time \[s\].
    pub dt: f64,
    /// Accepted steps after the tilt up to that step.
    pub steps: usize,
    /// SedFoam's 2-D velocity probe: u^s_x 0.5 mm below the bed's height
    /// at the tilt (h0, or h_bed where h0 is empty) \[m/s\].
    #[serde(default)]
    pub u_probe: Option<f64>,
    /// SedFoam's 2-D pressure probe: p of the bottom cell minus p of the
    /// first cell above that height with φ < φ_top \[Pa\].
    #[serde(default)]
    pub p_probe: Option<f64>,
}

/// Cell-centre profiles of one column (docs/OUTPUTS.md). Quantities of the
/// particle phase are `None` in cells without grains (φ < `solver.dry_phi`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    pub t: f64,
    pub t_star: f64,
    pub y: Vec<f64>,
    pub phi: Vec<f64>,
    pub phi_pl: Vec<Option<f64>>,
    pub us_x: Vec<Option<f64>>,
    pub us_y: Vec<Option<f64>>,
    pub uf_x: Vec<f64>,
    pub uf_y: Vec<f64>,
    pub p: Vec<f64>,
    pub p_particle: Vec<f64>,
    pub p_contact: Vec<f64>,
    pub p_shear: Vec<f64>,
    /// P - φ Δρ |g| cos θ (h_bed - y) below h_bed, P above.
    pub p_particle_excess: Vec<f64>,
    pub strain_rate: Vec<Option<f64>>,
    pub iv: Vec<Option<f64>>,
    pub delta: Vec<Option<f64>>,
}

/// The bed along the slope at one time: the surface of every x-column
/// (`slope.csv`, `fronts.csv` of a run on a box, docs/OUTPUTS.md).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SlopeRow {
    pub t: f64,
    /// Centre of each column \[m\].
    pub x: Vec<f64>,
    /// h_bed of each column \[m\].
    pub h_bed: Vec<Option<f64>>,
    /// u_surf of each column \[m/s\].
    pub u_surf: Vec<Option<f64>>,
    /// The upper front: distance from the upper wall (x = 0) to where h_bed
    /// first reaches half the reference height, linear between column
    /// centres (0 when the first column reaches it; `None` when none does)
    /// \[m\].
    pub front: Option<f64>,
    /// ∫φ dV / L \[m\].
    pub grain_volume: f64,
}

/// Cell-centre fields of the whole grid at one time (VTK output), cells in
/// the order i + nx j. Particle-phase values are NaN without grains.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldFrame {
    pub t: f64,
    pub x_faces: Vec<f64>,
    pub y_faces: Vec<f64>,
    pub scalars: Vec<(&'static str, Vec<f64>)>,
    /// (name, x components, y components).
    pub vectors: Vec<(&'static str, Vec<f64>, Vec<f64>)>,
}

/// The bed surface of a column.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    /// Height \[m\].
    pub h: f64,
    /// The cell at or below the surface whose centre it is interpolated from.
    pub below: usize,
    /// Interpolation weight of the cell above `below` (0 when `below` is the
    /// top cell).
    pub weight: f64,
}

/// The surface of a column with cell values `phi` on axis `y`: where φ,
/// linear between centres, falls to half its largest value (from the top).
/// `None` for a column without grains.
pub fn surface(y: &Axis, phi: &[f64]) -> Option<Surface> {
    let phi_max = phi.iter().copied().fold(0.0, f64::max);
    if phi_max <= 0.0 {
        return None;
    }
    let half = 0.5 * phi_max;
    let below = (0..phi.len()).rev().find(|&j| phi[j] >= half)?;
    if below + 1 == phi.len() {
        return Some(Surface {
            h: y.face(phi.len()),
            below,
            weight: 0.0,
        });
    }
    // φ_{below+1} < half ≤ φ_below.
    let weight = (phi[below] - half) / (phi[below] - phi[below + 1]);
    let (y0, y1) = (y.centre(below), y.centre(below + 1));
    Some(Surface {
        h: y0 + weight * (y1 - y0),
        below,
        weight,
    })
}

/// ∫_0^h q dy of cell values `q`, constant in each cell.
fn integral_below(y: &Axis, q: impl Fn(usize) -> f64, h: f64) -> f64 {
    let mut sum = 0.0;
    for j in 0..y.n() {
        let (lo, hi) = (y.face(j), y.face(j + 1));
        if lo >= h {
            break;
        }
        sum += q(j) * (hi.min(h) - lo);
    }
    sum
}

/// The paper's bed height (2.19): the top face of the highest cell with
/// φ > `phi_top`, and the mean φ below it; `None` if no cell is that dense.
pub fn paper_bed(y: &Axis, phi: &[f64], phi_top: f64) -> Option<(f64, f64)> {
    let top = (0..phi.len()).rev().find(|&j| phi[j] > phi_top)?;
    let h = y.face(top + 1);
    let m: f64 = (0..=top).map(|j| phi[j] * y.width(j)).sum();
    Some((h, m / h))
}

/// φ of column `i` of state `x`, by row.
pub fn column_phi(l: &Layout, x: &[f64], i: usize) -> Vec<f64> {
    (0..l.ny).map(|j| x[l.idx(i, j, PHI)]).collect()
}

/// Computes samples and profiles of one stage's states.
pub struct Diagnostics {
    pub grid: Grid,
    pub layout: Layout,
    pub closures: Closures,
    /// Bed-normal gravity |g| cos θ \[m s^-2\].
    pub g_normal: f64,
    /// φ_top of the paper's bed height.
    pub phi_top: f64,
    /// Cells below this φ have no grains: their particle-phase fields are
    /// empty in the profiles.
    pub dry_phi: f64,
    pub scales: Scales,
    /// Height of the probe of SedFoam's 2-D script, [`PROBE_DEPTH`] below
    /// the bed's height at the tilt (NaN: none) \[m\].
    pub probe_height: f64,
}

/// Depth of the velocity probe below the bed's height at the tilt
/// (SedFoam's 2-D script: 0.5 mm below h0) \[m\].
pub const PROBE_DEPTH: f64 = 5e-4;

/// A state with its cell fields, ready for diagnostics.
pub struct State<'a> {
    pub t: f64,
    pub x: &'a [f64],
    pub fields: &'a CellFields,
}

impl Diagnostics {
    /// The diagnostics of `disc`'s grid and closures.
    pub fn new(disc: &Discretisation, phi_top: f64, dry_phi: f64, scales: Scales) -> Diagnostics {
        // Every diagnostic reads the plane z = 0.
        assert!(
            disc.grid.is_flat_z(),
            "the diagnostics are those of a grid with a flat z"
        );
        Diagnostics {
            grid: disc.grid.clone(),
            layout: disc.layout,
            closures: disc.closures.clone(),
            g_normal: -disc.gravity[1],
            phi_top,
            dry_phi,
            scales,
            probe_height: f64::NAN,
        }
    }

    /// The same, with the probe below `h0`, the bed's height at the tilt.
    pub fn with_probe(mut self, h0: Option<f64>) -> Diagnostics {
        self.probe_height = h0.map_or(f64::NAN, |h| h - PROBE_DEPTH);
        self
    }

    /// φ of column `i`, by row.
    pub fn column_phi(&self, x: &[f64], i: usize) -> Vec<f64> {
        column_phi(&self.layout, x, i)
    }

    /// The rows of column `i` that a sample reads: up to the cell above the
    /// bed surface (all rows where there is none).
    pub fn rows_below_surface(&self, x: &[f64], i: usize) -> usize {
        let ny = self.layout.ny;
        surface(&self.grid.y, &self.column_phi(x, i)).map_or(ny, |s| (s.below + 2).min(ny))
    }

    /// ∫φ dV / L over the whole grid: grains per unit bed area \[m\].
    pub fn grain_volume(&self, x: &[f64]) -> f64 {
        let mut sum = 0.0;
        for j in 0..self.layout.ny {
            for i in 0..self.layout.nx {
                sum += x[self.layout.idx(i, j, PHI)] * self.grid.volume(i, j);
            }
        }
        sum / self.grid.x.length()
    }

    /// Velocity of x-slot `var` (US or UF) at the centre of cell (i, j): the
    /// mean of its two x-faces (walls at rest).
    fn centre_u(&self, x: &[f64], i: usize, j: usize, var: usize) -> f64 {
        let l = &self.layout;
        let face = |f: usize| {
            if self.grid.x.is_wall(f) {
                0.0
            } else {
                x[l.idx(f % l.nx, j, var)]
            }
        };
        0.5 * (face(i) + face(i + 1))
    }

    /// Velocity of y-slot `var` (VS or VF) at the centre of cell (i, j).
    fn centre_v(&self, x: &[f64], i: usize, j: usize, var: usize) -> f64 {
        let l = &self.layout;
        let face = |g: usize| {
            if self.grid.y.is_wall(g) {
                0.0
            } else {
                x[l.idx(i, g - 1, var)]
            }
        };
        0.5 * (face(j) + face(j + 1))
    }

    /// The time-series row of column `i`.
    pub fn sample(&self, s: &State, i: usize, dt: f64, steps: usize) -> Sample {
        let l = &self.layout;
        let y = &self.grid.y;
        let x = s.x;
        let phi = self.column_phi(x, i);
        let ny = l.ny;
        let cell = |j: usize| l.block(i, j);
        let us = |j: usize| self.centre_u(x, i, j, US);
        let surface = surface(y, &phi);
        let (h_bed, u_surf, phi_mean, iv_mean) = match surface {
            Some(sf) => {
                // The bed's velocity profile between cell centres, flat above
                // the centre of its top cell (a stress-free surface): at
                // h_bed, which is at or above that centre, the top cell's.
                let u = us(sf.below);
                let grains = integral_below(y, |j| phi[j], sf.h);
                let load = integral_below(y, |j| s.fields.p[cell(j)], sf.h);
                let shear = integral_below(y, |j| s.fields.strain[cell(j)], sf.h);
                let iv = self.closures.material.eta_f() * shear / load;
                (Some(sf.h), Some(u), Some(grains / sf.h), Some(iv))
            }
            None => (None, None, None, None),
        };
        let paper = (0..ny).rev().find(|&j| phi[j] > self.phi_top);
        let sedfoam = (0..ny)
            .find(|&j| phi[j] < SEDFOAM_SURFACE_PHI)
            .filter(|&j| j > 0);
        let p_bottom = x[l.idx(i, 0, P)];
        let v = self.scales.velocity;
        // SedFoam's 2-D probe: u^s_x at the fixed height (linear between
        // the centres around it), and the basal p minus p in the first cell
        // above the bed's height at the tilt that is looser than φ_top.
        let yp = self.probe_height;
        let u_probe = (yp.is_finite() && yp >= y.centre(0) && yp <= y.centre(ny - 1)).then(|| {
            let k = (0..ny - 1)
                .find(|&j| y.centre(j + 1) >= yp)
                .expect("yp within the centres");
            let w = (yp - y.centre(k)) / (y.centre(k + 1) - y.centre(k));
            (1.0 - w) * us(k) + w * us(k + 1)
        });
        let above = (0..ny).find(|&j| y.centre(j) > yp + PROBE_DEPTH && phi[j] < self.phi_top);
        let p_probe = above.map(|j| p_bottom - x[l.idx(i, j, P)]);
        Sample {
            t: s.t,
            t_star: s.t / self.scales.time,
            h_bed,
            u_surf,
            u_surf_star: u_surf.map(|u| u / v),
            phi_mean,
            iv_mean,
            phi_max: phi.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            p_bottom,
            p_bottom_star: p_bottom / self.scales.pressure,
            p_bottom_cell5: x[l.idx(i, SEDFOAM_BASAL_CELL.min(ny - 1), P)],
            h_bed_paper: paper.map(|j| y.face(j + 1)),
            u_surf_paper: paper.map(us),
            u_surf_sedfoam: sedfoam.map(us),
            grain_volume: self.grain_volume(x),
            dt,
            steps,
            u_probe,
            p_probe,
        }
    }

    /// The surface of every column, the upper front (relative to
    /// `h_ref`, the bed height at the tilt) and the grain volume.
    pub fn slope_row(&self, t: f64, x: &[f64], h_ref: f64) -> SlopeRow {
        let nx = self.layout.nx;
        let mut row = SlopeRow {
            t,
            x: (0..nx).map(|i| self.grid.x.centre(i)).collect(),
            grain_volume: self.grain_volume(x),
            ..SlopeRow::default()
        };
        for i in 0..nx {
            let sf = surface(&self.grid.y, &self.column_phi(x, i));
            row.h_bed.push(sf.map(|s| s.h));
            row.u_surf
                .push(sf.map(|s| self.centre_u(x, i, s.below, US)));
        }
        let half = 0.5 * h_ref;
        let h = |i: usize| row.h_bed[i].unwrap_or(0.0);
        row.front = (0..nx).find(|&i| h(i) >= half).map(|i| {
            if i == 0 {
                return 0.0;
            }
            let (x0, x1) = (self.grid.x.centre(i - 1), self.grid.x.centre(i));
            x0 + (half - h(i - 1)) / (h(i) - h(i - 1)) * (x1 - x0)
        });
        row
    }

    /// The cell-centre fields of the whole grid.
    pub fn fields(&self, s: &State) -> FieldFrame {
        let (nx, ny) = (self.layout.nx, self.layout.ny);
        let n = nx * ny;
        let columns: Vec<Profile> = (0..nx).map(|i| self.profile(s, i)).collect();
        let gather = |f: &dyn Fn(&Profile, usize) -> f64| -> Vec<f64> {
            let mut v = Vec::with_capacity(n);
            for j in 0..ny {
                for p in &columns {
                    v.push(f(p, j));
                }
            }
            v
        };
        let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
        let mixture = |p: &Profile, j: usize, us: Option<f64>, uf: f64| {
            p.phi[j] * us.unwrap_or(0.0) + (1.0 - p.phi[j]) * uf
        };
        FieldFrame {
            t: s.t,
            x_faces: self.grid.x.faces().to_vec(),
            y_faces: self.grid.y.faces().to_vec(),
            scalars: vec![
                ("phi", gather(&|p, j| p.phi[j])),
                ("p", gather(&|p, j| p.p[j])),
                ("p_particle", gather(&|p, j| p.p_particle[j])),
                ("phi_pl", gather(&|p, j| nan(p.phi_pl[j]))),
                ("iv", gather(&|p, j| nan(p.iv[j]))),
            ],
            vectors: vec![
                (
                    "u_solid",
                    gather(&|p, j| nan(p.us_x[j])),
                    gather(&|p, j| nan(p.us_y[j])),
                ),
                (
                    "u_fluid",
                    gather(&|p, j| p.uf_x[j]),
                    gather(&|p, j| p.uf_y[j]),
                ),
                (
                    "u_mixture",
                    gather(&|p, j| mixture(p, j, p.us_x[j], p.uf_x[j])),
                    gather(&|p, j| mixture(p, j, p.us_y[j], p.uf_y[j])),
                ),
            ],
        }
    }

    /// The profiles of column `i`.
    pub fn profile(&self, s: &State, i: usize) -> Profile {
        let l = &self.layout;
        let c = &self.closures;
        let x = s.x;
        let ny = l.ny;
        let phi_col = self.column_phi(x, i);
        let h_bed = surface(&self.grid.y, &phi_col).map_or(0.0, |sf| sf.h);
        let mut p = Profile {
            t: s.t,
            t_star: s.t / self.scales.time,
            ..Profile::default()
        };
        for j in 0..ny {
            let y = self.grid.y.centre(j);
            let phi = phi_col[j];
            let phi_pl = x[l.idx(i, j, PHI_PL)];
            let pc = c.contact_pressure(phi, phi_pl).value;
            let pss = x[l.idx(i, j, P_SS)];
            let pp = s.fields.p[l.block(i, j)];
            let strain = s.fields.strain[l.block(i, j)];
            let grains = phi >= self.dry_phi;
            let solid = |v: f64| grains.then_some(v);
            let delta = c
                .dilatancy
                .delta(&c.rheology, c.material.eta_f(), phi, strain, pp)
                .value;
            let weight = phi * c.material.delta_rho() * self.g_normal * (h_bed - y).max(0.0);
            p.y.push(y);
            p.phi.push(phi);
            p.phi_pl.push(solid(phi_pl));
            p.us_x.push(solid(self.centre_u(x, i, j, US)));
            p.us_y.push(solid(self.centre_v(x, i, j, VS)));
            p.uf_x.push(self.centre_u(x, i, j, UF));
            p.uf_y.push(self.centre_v(x, i, j, VF));
            p.p.push(x[l.idx(i, j, P)]);
            p.p_particle.push(pp);
            p.p_contact.push(pc);
            p.p_shear.push(pss);
            p.p_particle_excess.push(pp - weight);
            p.strain_rate.push(solid(strain));
            p.iv.push(solid(c.viscous_number(strain, pp)));
            p.delta.push(solid(delta));
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn surface_is_continuous_and_sub_cell() {
        let y = Axis::uniform(10, 1.0, false);
        // A bed of 4 full cells at 0.6 and a top cell filling from 0 to 1.
        let mut last = None;
        for k in 0..=100 {
            let f = k as f64 / 100.0;
            let mut phi = vec![0.6; 4];
            phi.extend([0.6 * f, 0.0, 0.0, 0.0, 0.0, 0.0]);
            let s = surface(&y, &phi).unwrap();
            // Within 0.1 cell of the volume-equivalent surface 0.4 + 0.1 f.
            assert!((s.h - (0.4 + 0.1 * f)).abs() <= 0.01, "f {f}: h {}", s.h);
            if let Some(prev) = last {
                assert!(s.h >= prev && s.h - prev < 0.005, "jump at f {f}");
            }
            last = Some(s.h);
        }
        assert!(surface(&y, &[0.0; 10]).is_none());
        // A dilated bed below 0.55 everywhere still has a surface.
        let mut phi = vec![0.52; 5];
        phi.extend([0.0; 5]);
        let s = surface(&y, &phi).unwrap();
        assert!((s.h - 0.5).abs() < 1e-12, "{}", s.h);
        assert!(paper_bed(&y, &phi, 0.55).is_none());
    }

    #[test]
    fn integral_below_counts_the_part_cell() {
        let y = Axis::uniform(4, 1.0, false);
        let v = integral_below(&y, |j| (j + 1) as f64, 0.6);
        assert!((v - (0.25 + 2.0 * 0.25 + 3.0 * 0.1)).abs() < 1e-12);
    }
}
