//! Uniform steady flow on a slope: the references of the steady tests.
//!
//! In steady uniform flow the particle pressure carries the buoyant weight
//! above, P(y) = Δρ|g| cos θ ∫_y^h φ dy', the shear stress is P tan θ, and
//! each depth is in the steady rheological state: μ(I_v) + μ_f(φ, I_v) =
//! tan θ, p_ss = p_∞(φ, ‖D‖), ‖D‖ = I_v P / η_f, and φ_pl does not change:
//! δ = 0, i.e. φ = φ_∞(I_v) (docs/MODEL.md §8), *or* φ_pl sits on a bound of its
//! clip with the source pushing against it. Then, with M = ∫φ dy and
//! P_b = Δρ|g| cos θ M at the base, changing the variable from y to P
//! (dP = -Δρ|g| cos θ φ dy):
//!
//!   u_surf = ∫_0^{P_b} I_v P / (η_f Δρ|g| cos θ φ) dP.
//!
//! [`steady_state`] is the closed form of docs/MODEL.md §8 (φ = φ_∞ at every
//! depth: u_surf = I_v Δρ|g| cos θ M² / (2 η_f φ)). [`steady_flow`]
//! evaluates the integral with the clip: where φ_∞ would need φ_pl below
//! 0.48 (or above 0.585) for the contact pressure to carry
//! P - p_∞, φ_pl is pinned on the bound and φ solves
//! p_c(φ, φ_pl,bound) + p_∞(φ, ‖D‖) = P instead (denser than φ_∞: the layer
//! is thinner and slower). Without an active clip and without a top wall
//! the two agree. The column of docs/MODEL.md §5 has a no-slip top wall: the
//! clear fluid above the bed is then a Couette flow whose stress
//! η_f u_surf/(h1 - h) retards every depth of the layer; small (3e-4 Pa at
//! 28°), but near yield u_surf is so sensitive to the stress ratio that it
//! is 0.3–1.5 % of u_surf. [`steady_flow`] includes it when given h1.

use crate::closures::{Closures, Form};

/// The uniform steady flow of docs/MODEL.md §8.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteadyState {
    pub iv: f64,
    pub phi: f64,
    pub u_surf: f64,
}

/// Solves μ(I_v) + μ_f(I_v) = tan θ with φ = φ_∞(I_v), then
/// u_surf = I_v Δρ |g| cos θ M² / (2 ρf νf φ). `None` below yield.
pub fn steady_state(
    c: &Closures,
    slope_deg: f64,
    gravity: f64,
    grain_volume: f64,
) -> Option<SteadyState> {
    let tan = slope_deg.to_radians().tan();
    let excess = |iv: f64| c.rheology.mu(iv) + fluid_friction(c, c.rheology.phi_inf(iv), iv) - tan;
    let iv = bisect_log(excess)?;
    let phi = c.rheology.phi_inf(iv);
    let cos = slope_deg.to_radians().cos();
    let m = &c.material;
    let u_surf =
        iv * m.delta_rho() * gravity * cos * grain_volume * grain_volume / (2.0 * m.eta_f() * phi);
    Some(SteadyState { iv, phi, u_surf })
}

/// The steady flow with the φ_pl clip and the top wall (module
/// documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteadyFlow {
    /// Surface velocity [m/s].
    pub u_surf: f64,
    /// Layer thickness ∫ dy \[m\].
    pub h: f64,
    /// φ at the base.
    pub phi_bottom: f64,
    /// Fraction of the grains (of the load) at depths where φ_pl is pinned.
    pub clipped_fraction: f64,
    /// Shear stress of the clear fluid between the bed and the top wall,
    /// η_f u_surf / (h1 - h) \[Pa\] (0 without a wall).
    pub wall_stress: f64,
}

/// The steady flow with the φ_pl clip, by Simpson's rule on `intervals`
/// (even) intervals in P. With `column_height` h1, the clear fluid above the
/// bed is a Couette flow between the bed surface and the no-slip top wall
/// (docs/MODEL.md §5): its stress τ_w = η_f u_surf/(h1 - h) retards the whole
/// layer, μ(I_v) + μ_f = tan θ - τ_w/P, solved by fixed-point iteration
/// on u_surf. `None` below yield.
pub fn steady_flow(
    c: &Closures,
    slope_deg: f64,
    gravity: f64,
    grain_volume: f64,
    column_height: Option<f64>,
    intervals: usize,
) -> Option<SteadyFlow> {
    steady_state(c, slope_deg, gravity, grain_volume)?;
    let mut wall_stress = 0.0;
    let mut flow = integrate(c, slope_deg, gravity, grain_volume, 0.0, intervals)?;
    if let Some(h1) = column_height {
        for _ in 0..100 {
            let next = c.material.eta_f() * flow.u_surf / (h1 - flow.h);
            let converged = (next - wall_stress).abs() <= 1e-14 * next;
            wall_stress = next;
            flow = integrate(c, slope_deg, gravity, grain_volume, wall_stress, intervals)?;
            if converged {
                break;
            }
        }
    }
    Some(flow)
}

/// The integrals of [`steady_flow`] for a given wall stress.
fn integrate(
    c: &Closures,
    slope_deg: f64,
    gravity: f64,
    grain_volume: f64,
    wall_stress: f64,
    intervals: usize,
) -> Option<SteadyFlow> {
    let tan = slope_deg.to_radians().tan();
    let cos = slope_deg.to_radians().cos();
    let m = &c.material;
    let unit = m.delta_rho() * gravity * cos;
    let p_base = unit * grain_volume;
    let n = intervals + intervals % 2;
    let (mut u, mut h, mut clipped) = (0.0, 0.0, 0usize);
    let mut phi_bottom = 0.0;
    for k in 0..=n {
        let p = p_base * k as f64 / n as f64;
        let (phi, iv, pinned) = local_state(c, tan, wall_stress, p)?;
        let w = if k == 0 || k == n {
            1.0
        } else if k % 2 == 1 {
            4.0
        } else {
            2.0
        };
        u += w * iv * p / (m.eta_f() * unit * phi);
        h += w / (unit * phi);
        clipped += usize::from(pinned && k > 0);
        phi_bottom = phi;
    }
    let dp = p_base / n as f64;
    Some(SteadyFlow {
        u_surf: u * dp / 3.0,
        h: h * dp / 3.0,
        phi_bottom,
        clipped_fraction: clipped as f64 / n as f64,
        wall_stress,
    })
}

/// (φ, I_v, pinned) of the steady state at load P under the stress ratio
/// tan θ - τ_w/P.
fn local_state(c: &Closures, tan: f64, wall_stress: f64, p: f64) -> Option<(f64, f64, bool)> {
    let eta = c.material.eta_f();
    let d = &c.dilatancy;
    let ratio = if p > 0.0 { tan - wall_stress / p } else { tan };
    // Unsheared (a plug under the wall stress) where the ratio is below
    // yield: I_v = 0, φ = φc.
    let Some(iv0) =
        bisect_log(|iv| c.rheology.mu(iv) + fluid_friction(c, c.rheology.phi_inf(iv), iv) - ratio)
    else {
        return Some((c.rheology.phi_c, 0.0, false));
    };
    let phi_inf = c.rheology.phi_inf(iv0);
    if p <= 0.0 {
        return Some((phi_inf, iv0, false));
    }
    // The φ_pl for which p_c(φ_∞, φ_pl) carries what p_∞ does not.
    let needed = p - c.p_inf(phi_inf, iv0 * p / eta).value;
    let gap = (c.contact.phi_rcp - phi_inf).max(c.contact.gap_floor);
    // With the paper's p_∞ (2.15), p_∞(φ_∞(I_v), ‖D‖) = η_f‖D‖/I_v = P
    // identically: `needed` is round-off and the contact pressure vanishes.
    let phi_pl = if needed.abs() <= 1e-9 * p {
        return Some((phi_inf, iv0, false));
    } else if needed > 0.0 {
        phi_inf - (needed * gap.powi(5) / c.contact.e_modulus).cbrt()
    } else {
        // p_∞(φ_∞) alone exceeds the load: φ < φ_∞, δ < 0, and φ_pl rises
        // to its upper bound.
        f64::INFINITY
    };
    let bound = if phi_pl < d.phi_pl_min {
        d.phi_pl_min
    } else if phi_pl > d.phi_pl_max {
        d.phi_pl_max
    } else {
        return Some((phi_inf, iv0, false));
    };
    // Pinned: φ such that p_c(φ, bound) + p_∞(φ, ‖D‖(φ)) = P.
    let iv_of = |phi: f64| bisect_log(|iv| c.rheology.mu(iv) + fluid_friction(c, phi, iv) - ratio);
    let excess = |phi: f64| -> Option<f64> {
        let iv = iv_of(phi)?;
        Some(c.contact_pressure(phi, bound).value + c.p_inf(phi, iv * p / eta).value - p)
    };
    let (mut lo, mut hi) = if bound == d.phi_pl_min {
        (phi_inf, c.contact.phi_rcp - 1e-12)
    } else {
        (1e-9, phi_inf)
    };
    while hi - lo > 1e-15 {
        let mid = 0.5 * (lo + hi);
        if excess(mid)? < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let phi = 0.5 * (lo + hi);
    Some((phi, iv_of(phi)?, true))
}

/// Root of an increasing `f` on I_v ∈ [1e-14, 1] by bisection in log I_v;
/// `None` if it has no sign change there (below yield).
fn bisect_log(f: impl Fn(f64) -> f64) -> Option<f64> {
    let (mut lo, mut hi) = (1e-14f64, 1.0f64);
    if f(lo) > 0.0 || f(hi) < 0.0 {
        return None;
    }
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        if f(mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi / lo < 1.0 + 1e-15 {
            break;
        }
    }
    Some((lo * hi).sqrt())
}

/// μ_f = τ^f_xy / P in simple shear at (φ, I_v), by closure form.
fn fluid_friction(c: &Closures, phi: f64, iv: f64) -> f64 {
    match c.fluid_stress {
        Form::Sedfoam => (1.0 + 2.5 * phi / (1.0 - (phi / c.phi_mg).min(0.99))) * iv,
        Form::Paper => (1.0 - phi) * (iv + 2.5 * phi * iv.sqrt()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steady_state_matches_the_published_closed_form() {
        // docs/MODEL.md §8: the closed form with SedFoam's closures gives
        // v* ≈ 0.0118 at 25° with the present rheology.
        let c = Closures::montella2021();
        let s = steady_state(&c, 25.0, 9.81, 3.05e-3).unwrap();
        let v_star = s.u_surf / (9.81f64 * 160e-6).sqrt();
        assert!((v_star - 0.0118).abs() < 0.0005, "v* = {v_star}");
        // Below yield (tan θ < μs) there is no flow.
        assert!(steady_state(&c, 20.0, 9.81, 3.05e-3).is_none());
    }

    #[test]
    fn without_an_active_clip_the_quadrature_is_the_closed_form() {
        let c = Closures::montella2021();
        let s = steady_state(&c, 25.0, 9.81, 3.05e-3).unwrap();
        let f = steady_flow(&c, 25.0, 9.81, 3.05e-3, None, 200).unwrap();
        assert_eq!(f.clipped_fraction, 0.0);
        assert!((f.u_surf / s.u_surf - 1.0).abs() < 1e-12, "{f:?} {s:?}");
        assert!((f.h * s.phi / 3.05e-3 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_pinned_plastic_fraction_makes_the_layer_denser_and_slower() {
        // Lift the lower clip until it binds in the lower part of the layer.
        let mut c = Closures::montella2021();
        let free = steady_state(&c, 25.0, 9.81, 3.05e-3).unwrap();
        c.dilatancy.phi_pl_min = free.phi - 0.02;
        let f = steady_flow(&c, 25.0, 9.81, 3.05e-3, None, 400).unwrap();
        assert!(
            f.clipped_fraction > 0.1 && f.clipped_fraction < 1.0,
            "{f:?}"
        );
        assert!(f.phi_bottom > free.phi);
        assert!(f.h < 3.05e-3 / free.phi);
        assert!(f.u_surf < free.u_surf);
        // The quadrature converges (the kink at the clip onset is first
        // order in one interval: O(dP²) overall).
        let fine = steady_flow(&c, 25.0, 9.81, 3.05e-3, None, 1600).unwrap();
        assert!((f.u_surf / fine.u_surf - 1.0).abs() < 1e-4);
    }
}
