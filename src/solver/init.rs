//! Initial states: the settling suspension and the static equilibrium bed.
//!
//! The paper lets a suspension settle for ~200 s at θ = 0 with φ_pl frozen.
//! The settled bed is a static equilibrium of the discrete equations,
//! u = 0, p = 0, p_ss = 0 and, at every interior y-face,
//!   P_below = P_above + Δρ |g| cos θ W,
//! where W is the weight content of the face (docs/NUMERICS.md §3) and
//! P = max(p_c(φ, φ_pl), P_min). [`static_bed`] solves this directly by
//! shooting down from the bed surface; [`bed_for_phi0`] finds the φ_pl,0
//! that gives a target depth-averaged φ0 (φ0 is increasing in φ_pl,0).

use super::layout::{Layout, PHI, PHI_PL};
use crate::closures::Closures;
use crate::mesh::Grid;

/// The paper's initial suspension: φ(y) = φs ½ [1 + tanh((y_s - y)/w)],
/// scaled so that the discrete grain volume Σ φ Δy equals `grain_volume`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Suspension {
    pub phi: f64,
    pub height: f64,
    pub edge: f64,
}

impl Suspension {
    /// SedFoam's tutorial profile (its 1DWetAvalanche case).
    pub const MONTELLA2021: Suspension = Suspension {
        phi: 0.552,
        height: 0.005522,
        edge: 0.0005,
    };

    /// φ per cell row of `grid`.
    pub fn profile(&self, grid: &Grid, grain_volume: f64) -> Vec<f64> {
        let ny = grid.ny();
        let raw: Vec<f64> = (0..ny)
            .map(|j| {
                let y = grid.y.centre(j);
                self.phi * 0.5 * (1.0 + ((self.height - y) / self.edge).tanh())
            })
            .collect();
        let total: f64 = (0..ny).map(|j| raw[j] * grid.y.width(j)).sum();
        raw.iter().map(|p| p * grain_volume / total).collect()
    }
}

/// A state with the given φ rows, uniform φ_pl, and everything else zero.
pub fn state_from_rows(layout: &Layout, phi_rows: &[f64], phi_pl: f64) -> Vec<f64> {
    let mut x = vec![0.0; layout.len()];
    for j in 0..layout.ny {
        for i in 0..layout.columns() {
            x[layout.idx(i, j, PHI)] = phi_rows[j];
            x[layout.idx(i, j, PHI_PL)] = phi_pl;
        }
    }
    x
}

/// Solves P(φ_lo) = P_hi + load(φ_lo) for the cell below a face, where
/// `load` is affine and nondecreasing. P is convex increasing above φ_pl,
/// so the root above φ_pl is unique; bisection brackets it.
fn solve_below(c: &Closures, phi_pl: f64, target: impl Fn(f64) -> f64) -> f64 {
    // The target is at least P_min, so the root of the unfloored p_c is also
    // a root of max(p_c, P_min) — the upper end of the floor's plateau,
    // where every φ in [φ_pl, φ*] would do: taking it keeps the profile
    // continuous in the load (see `shoot`).
    let f = |phi: f64| c.contact_pressure(phi, phi_pl).value - target(phi);
    let mut lo = phi_pl;
    let mut hi = c.contact.phi_rcp;
    if f(lo) >= 0.0 {
        return lo;
    }
    // Newton safeguarded by the bracket (bisection when a step leaves it).
    let mut x = 0.5 * (lo + hi);
    for _ in 0..200 {
        let fx = f(x);
        if fx == 0.0 {
            return x;
        }
        if fx < 0.0 {
            lo = x;
        } else {
            hi = x;
        }
        if hi - lo < 1e-16 {
            break;
        }
        let dp = c.contact_pressure(x, phi_pl).d_phi;
        let eps = 1e-9;
        let dload = (target(x) - target(x - eps)) / eps;
        let slope = dp - dload;
        let newton = x - fx / slope;
        let next = if slope > 0.0 && newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if (next - x).abs() < 1e-17 {
            return next;
        }
        x = next;
    }
    0.5 * (lo + hi)
}

/// The discrete static profile with the top non-empty cell at `s`: cell
/// floor(s) holds φ* (s - floor(s)), cells above are empty. φ* is the
/// largest packing whose particle pressure is still the floor,
/// p_c(φ*) = P_min: a cell loaded by a nearly empty one above takes φ*, so
/// the profile — and its grain volume — is continuous in s. (With φ_pl in
/// its place the volume jumps at every face by the width of the floor's
/// plateau, (P_min gap⁵/E)^{1/3} ≈ 3e-4 in φ, and the bisection of
/// `static_bed` could end on the jump with a negative top cell.)
fn shoot(grid: &Grid, c: &Closures, phi_pl: f64, g_normal: f64, s: f64) -> Vec<f64> {
    let ny = grid.ny();
    let mut phi = vec![0.0; ny];
    let top = (s.floor() as usize).min(ny - 1);
    let unloaded = c.contact.invert(c.p_min, phi_pl);
    phi[top] = unloaded * (s - top as f64).clamp(0.0, 1.0);
    let rho_g = c.material.delta_rho() * g_normal;
    let p_of = |phi: f64| (c.contact_pressure(phi, phi_pl).value).max(c.p_min);
    let mut p_hi = p_of(phi[top]);
    for lo in (0..top).rev() {
        let hi = lo + 1;
        let above = if hi + 1 < ny { phi[hi + 1] } else { 0.0 };
        let (w_lo, w_hi) = (grid.y.width(lo), grid.y.width(hi));
        let phi_hi = phi[hi];
        let fixed = w_hi * phi_hi - 0.5 * w_hi * phi_hi.min(above);
        let load = |x: f64| rho_g * (0.5 * w_lo * x.min(phi_hi) + fixed);
        let phi_lo = solve_below(c, phi_pl, |x| p_hi + load(x));
        phi[lo] = phi_lo;
        p_hi = p_of(phi_lo);
    }
    phi
}

/// One end of a bracket: the abscissa, f there, and what f computed.
struct End<T> {
    x: f64,
    f: f64,
    data: T,
}

/// Illinois (modified regula falsi) for the root of an increasing,
/// continuous f on the bracket `lo` (f < 0) .. `hi` (f ≥ 0); stops when
/// the bracket is narrower than `tol_x` or |f| ≤ `tol_f` at the new point.
/// It converges superlinearly: ~10 evaluations instead of ~45 for
/// bisection to the same width. Returns the final bracket, whose `hi` end
/// still has f ≥ 0.
fn illinois<T>(
    mut lo: End<T>,
    mut hi: End<T>,
    mut f: impl FnMut(f64) -> (f64, T),
    tol_x: f64,
    tol_f: f64,
) -> (End<T>, End<T>) {
    // -1: the last new point replaced `lo`, 1: it replaced `hi`.
    let mut side = 0;
    let (mut f_lo, mut f_hi) = (lo.f, hi.f);
    for _ in 0..200 {
        if hi.x - lo.x < tol_x {
            break;
        }
        let secant = if f_hi != f_lo {
            hi.x - f_hi * (hi.x - lo.x) / (f_hi - f_lo)
        } else {
            0.5 * (lo.x + hi.x)
        };
        let x = if secant > lo.x && secant < hi.x {
            secant
        } else {
            0.5 * (lo.x + hi.x)
        };
        let (fx, data) = f(x);
        let end = End { x, f: fx, data };
        let done = fx.abs() <= tol_f;
        if fx < 0.0 {
            lo = end;
            f_lo = fx;
            if side == -1 {
                f_hi *= 0.5;
            }
            side = -1;
        } else {
            hi = end;
            f_hi = fx;
            if side == 1 {
                f_lo *= 0.5;
            }
            side = 1;
        }
        if done {
            break;
        }
    }
    (lo, hi)
}

/// The static equilibrium bed of grain volume `grain_volume` \[m\] with
/// uniform φ_pl at bed-normal gravity `g_normal` = |g| cos θ.
pub fn static_bed(
    grid: &Grid,
    c: &Closures,
    phi_pl: f64,
    grain_volume: f64,
    g_normal: f64,
) -> Vec<f64> {
    let ny = grid.ny();
    let mass = |phi: &[f64]| (0..ny).map(|j| phi[j] * grid.y.width(j)).sum::<f64>();
    // The grain volume of the profile with its surface at s (in cells) is
    // continuous and increasing in s; find where it equals `grain_volume`.
    let excess = |s: f64| {
        let phi = shoot(grid, c, phi_pl, g_normal, s);
        (mass(&phi) - grain_volume, phi)
    };
    let (f_lo, phi_lo) = excess(0.0);
    let (f_hi, phi_hi) = excess(ny as f64 - 1e-9);
    assert!(f_hi >= 0.0, "grain volume exceeds what the column can hold");
    let (_, hi) = illinois(
        End {
            x: 0.0,
            f: f_lo,
            data: phi_lo,
        },
        End {
            x: ny as f64 - 1e-9,
            f: f_hi,
            data: phi_hi,
        },
        excess,
        1e-13,
        1e-16 * grain_volume,
    );
    // Remove the remaining excess (≥ 0) from the partly filled top cell so
    // the grain volume is exact.
    let mut best = hi.data;
    let top = (0..ny).rev().find(|&j| best[j] > 0.0).unwrap_or(0);
    let excess = mass(&best) - grain_volume;
    best[top] -= excess / grid.y.width(top);
    assert!(
        best[top] >= 0.0,
        "static bed: negative top cell {} (grain volume not continuous in the surface position)",
        best[top]
    );
    best
}

/// Bed height h (top face of the highest cell with φ > φ_top) and the
/// depth-averaged φ over [0, h], eq. (2.19).
pub fn bed_height_and_phi(grid: &Grid, phi: &[f64], phi_top: f64) -> (f64, f64) {
    let Some(top) = (0..grid.ny()).rev().find(|&j| phi[j] > phi_top) else {
        return (0.0, 0.0);
    };
    let h = grid.y.face(top + 1);
    let m: f64 = (0..=top).map(|j| phi[j] * grid.y.width(j)).sum();
    (h, m / h)
}

/// Finds φ_pl,0 in [lo, hi] whose static bed has depth-averaged φ0 = target.
/// Returns `None` if the target is outside the reachable range.
pub fn bed_for_phi0(
    grid: &Grid,
    c: &Closures,
    target_phi0: f64,
    grain_volume: f64,
    g_normal: f64,
    phi_top: f64,
    (lo, hi): (f64, f64),
) -> Result<(f64, Vec<f64>), (f64, f64)> {
    let phi0_of = |phi_pl: f64| {
        let phi = static_bed(grid, c, phi_pl, grain_volume, g_normal);
        (bed_height_and_phi(grid, &phi, phi_top).1, phi)
    };
    let (f_lo, bed_lo) = phi0_of(lo);
    let (f_hi, bed_hi) = phi0_of(hi);
    if !(f_lo..=f_hi).contains(&target_phi0) {
        return Err((f_lo, f_hi));
    }
    // φ0(φ_pl,0) is smooth and increasing.
    let (lo, hi) = illinois(
        End {
            x: lo,
            f: f_lo - target_phi0,
            data: bed_lo,
        },
        End {
            x: hi,
            f: f_hi - target_phi0,
            data: bed_hi,
        },
        |phi_pl| {
            let (phi0, bed) = phi0_of(phi_pl);
            (phi0 - target_phi0, bed)
        },
        1e-13,
        1e-13,
    );
    let best = if lo.f.abs() < hi.f.abs() { lo } else { hi };
    Ok((best.x, best.data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suspension_holds_the_grain_volume() {
        let grid = Grid::column(250, 0.03, 1.0, 3e-4);
        let phi = Suspension::MONTELLA2021.profile(&grid, 3.05e-3);
        let m: f64 = (0..250).map(|j| phi[j] * grid.y.width(j)).sum();
        assert!((m - 3.05e-3).abs() < 1e-15);
        assert!((phi[0] - 0.552).abs() < 2e-3);
    }

    /// SedFoam's own 250-cell deposits, measured on this kind of machine
    /// (reference/data/sedfoam_runs/summary.csv): (φ_pl,0, φ0, h0).
    const SEDFOAM_DEPOSITS: [(f64, f64, f64); 2] =
        [(0.575, 0.59091, 5.04e-3), (0.516, 0.56217, 4.92e-3)];

    /// The grain volume is continuous in the surface position, so the
    /// bisection always closes in the top cell: no negative φ and the
    /// volume exact. (A jump of 8e-8 m at every face, the width of the
    /// P_min plateau, once left φ = -1.2e-4 in the top cell of the
    /// φ0 = 0.578 bed on 125 cells: that case is the last one here.)
    #[test]
    fn static_bed_volume_is_continuous_in_the_surface_position() {
        let c = Closures::montella2021();
        let grid = Grid::column(125, 0.03, 1.0, 3e-4);
        let mass = |phi: &[f64]| (0..125).map(|j| phi[j] * grid.y.width(j)).sum::<f64>();
        for phi_pl in [0.50, 0.5519467623524307, 0.585] {
            for face in [10.0, 22.0, 40.0] {
                let below = mass(&shoot(&grid, &c, phi_pl, 9.81, face - 1e-12));
                let above = mass(&shoot(&grid, &c, phi_pl, 9.81, face + 1e-12));
                assert!(
                    (above - below).abs() < 1e-11,
                    "φ_pl {phi_pl}, face {face}: volume jumps by {:e} m",
                    above - below
                );
            }
        }
        let phi = static_bed(&grid, &c, 0.5519467623524307, 3.05e-3, 9.81);
        assert!((mass(&phi) - 3.05e-3).abs() < 1e-15);
        assert!(phi.iter().all(|&p| p >= 0.0), "negative φ in {phi:?}");
    }

    #[test]
    fn static_bed_matches_sedfoam_deposits() {
        let grid = Grid::column(250, 0.03, 1.0, 3e-4);
        let c = Closures::montella2021();
        for (phi_pl, phi0_ref, h0_ref) in SEDFOAM_DEPOSITS {
            let phi = static_bed(&grid, &c, phi_pl, 3.05e-3, 9.81);
            let (h, phi0) = bed_height_and_phi(&grid, &phi, 0.55);
            assert!((phi0 - phi0_ref).abs() < 5e-4, "phi0 {phi0} vs {phi0_ref}");
            // The bed surface is known to ±1 cell (0.12 mm): partly filled
            // cells are held differently in the two codes.
            assert!((h - h0_ref).abs() < 1.5 * 0.12e-3, "h0 {h} vs {h0_ref}");
            let m: f64 = (0..250).map(|j| phi[j] * grid.y.width(j)).sum();
            assert!((m - 3.05e-3).abs() < 1e-17);
        }
        // SedFoam's tutorial deposit: bottom φ 0.5936 for φ_pl,0 = 0.575.
        let phi = static_bed(&grid, &c, 0.575, 3.05e-3, 9.81);
        assert!((phi[0] - 0.5936).abs() < 2e-4, "bottom {}", phi[0]);
    }

    #[test]
    fn phi0_inversion_recovers_sedfoam_plastic_fractions() {
        let grid = Grid::column(250, 0.03, 1.0, 3e-4);
        let c = Closures::montella2021();
        for (phi_pl, phi0, _) in SEDFOAM_DEPOSITS {
            let (found, phi) =
                bed_for_phi0(&grid, &c, phi0, 3.05e-3, 9.81, 0.55, (0.48, 0.585)).unwrap();
            assert!(
                (found - phi_pl).abs() < 1.5e-3,
                "phi0 {phi0}: phi_pl {found} vs {phi_pl}"
            );
            let (_, got) = bed_height_and_phi(&grid, &phi, 0.55);
            assert!((got - phi0).abs() < 1e-9);
        }
    }
}
