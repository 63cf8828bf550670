//! Shear-induced particle pressure p_ss.
//!
//! Steady value p_∞ = ρf νf ‖D‖ [φ / g]², with the gap g by closure set:
//! - SedFoam (default): g = max(φ_mG - φ, 1e-3), φ_mG = 0.62.
//! - Paper, eq. (2.15): ρf νf ‖D‖ (1 - φc/φ)^-2 = ρf νf ‖D‖ [φ/(φc - φ)]², the
//!   inverse of φ_∞(I_v) = φc/(1 + √I_v) (2.14), regularised (below).
//!
//! The printed form diverges at φ = φc, and a dense bed starts above φc
//! (0.592 > 0.585), where it has no meaning (no steady shear exists denser
//! than φc). Its gap is therefore G(φc - φ): exactly φc - φ where
//! φ ≤ φc - [`PAPER_ONSET`] (0.01), and above that a smooth continuation
//! that approaches the same bound [`GAP_FLOOR`] = 1e-3 as SedFoam's form:
//!
//!   G(x) = g_f + (x_1 - g_f) exp((x - x_1)/(x_1 - g_f))   for x < x_1,
//!
//! with x_1 = 0.01, g_f = 1e-3: continuous with its first derivative at
//! x_1, decreasing, and ≥ g_f. Cutting the printed form abruptly at a gap
//! of 1e-3 makes p_∞ rise from 3.3e3 ρf νf ‖D‖ to 3.4e5 ρf νf ‖D‖ within
//! Δφ = 0.009 below φc, and a dense bed that dilates through that band
//! with K2 ≥ 2–10 makes its step collapse within seconds; a continuation
//! over [φc - 0.01, φc] runs (docs/NUMERICS.md §6 item 7 has the
//! measurements).
//!
//! Relaxation, eq. (2.23) with dγ/dt = ‖D‖:
//!   ∂p_ss/∂t + u^s·∇p_ss = K2 φ ‖D‖ (p_∞ - p_ss),   then p_ss ≥ 0.

/// Floor on the gap of both forms \[-\]: SedFoam's bound on φ_mG - φ, and
/// the value the regularised printed gap tends to far above φc.
pub const GAP_FLOOR: f64 = 1e-3;

/// Distance below φc from which the printed (2.15) is regularised \[-\].
pub const PAPER_ONSET: f64 = 0.01;

/// Steady shear-induced pressure and partials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PInf {
    /// p_∞ \[Pa\].
    pub value: f64,
    /// ∂p_∞/∂φ \[Pa\].
    pub d_phi: f64,
    /// ∂p_∞/∂‖D‖ [Pa s].
    pub d_strain: f64,
}

/// SedFoam's p_∞(φ, ‖D‖): gap max(φ_mG - φ, [`GAP_FLOOR`]).
pub fn p_inf_sedfoam(eta_f: f64, phi_mg: f64, phi: f64, strain: f64) -> PInf {
    let raw_gap = phi_mg - phi.max(0.0);
    let (gap, d_gap) = if raw_gap > GAP_FLOOR {
        (raw_gap, 1.0)
    } else {
        (GAP_FLOOR, 0.0)
    };
    with_gap(eta_f, phi, strain, gap, d_gap)
}

/// The printed p_∞ (2.15), regularised above φc - [`PAPER_ONSET`] (module
/// documentation).
pub fn p_inf_paper(eta_f: f64, phi_c: f64, phi: f64, strain: f64) -> PInf {
    let (gap, d_gap) = paper_gap(phi_c - phi.max(0.0));
    with_gap(eta_f, phi, strain, gap, d_gap)
}

/// G(x) and dG/dx of the regularised printed gap.
pub fn paper_gap(x: f64) -> (f64, f64) {
    if x >= PAPER_ONSET {
        (x, 1.0)
    } else {
        let w = PAPER_ONSET - GAP_FLOOR;
        let e = ((x - PAPER_ONSET) / w).exp();
        (GAP_FLOOR + w * e, e)
    }
}

/// η ‖D‖ (φ/g)² with the gap g(φ_ref - φ) and dg/d(φ_ref - φ) = `d_gap`.
fn with_gap(eta_f: f64, phi: f64, strain: f64, gap: f64, d_gap: f64) -> PInf {
    let phi = phi.max(0.0);
    let q = phi / gap;
    // dq/dφ = 1/g + (φ/g²) dg/dx, since x = φ_ref - φ.
    let dq = 1.0 / gap + phi * d_gap / (gap * gap);
    PInf {
        value: eta_f * strain * q * q,
        d_phi: eta_f * strain * 2.0 * q * dq,
        d_strain: eta_f * q * q,
    }
}

/// Relaxation source K2 φ ‖D‖ (p_∞ - p_ss) and partials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Source {
    /// Source [Pa s^-1].
    pub value: f64,
    pub d_phi: f64,
    pub d_strain: f64,
    pub d_p_ss: f64,
}

/// Eq. (2.23) right-hand side.
pub fn source(k2: f64, pinf: PInf, phi: f64, strain: f64, p_ss: f64) -> Source {
    let phi = phi.max(0.0);
    let rate = k2 * phi * strain;
    let gap = pinf.value - p_ss;
    Source {
        value: rate * gap,
        d_phi: k2 * strain * gap + rate * pinf.d_phi,
        d_strain: k2 * phi * gap + rate * pinf.d_strain,
        d_p_ss: -rate,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closures::Closures;
    use crate::closures::testing::{close, fd, fd_step};
    use proptest::prelude::*;

    #[test]
    fn sedfoam_example() {
        // SedFoam's form: φ = 0.59, ‖D‖ = 0.1 s^-1 gives p_∞ = 3.7 Pa.
        let c = Closures::montella2021();
        let v = c.p_inf(0.59, 0.1).value;
        assert!((v - 3.7).abs() < 0.05, "{v}");
    }

    #[test]
    fn paper_form_inverts_eq_2_14() {
        // p_∞ from (2.15) at φ = φ_∞(I_v) must give back I_v = η‖D‖/p_∞.
        let mut c = Closures::montella2021();
        c.shear_pressure = crate::closures::Form::Paper;
        let iv: f64 = 1e-3;
        let phi = c.rheology.phi_inf(iv);
        let strain = 0.2;
        let p = c.p_inf(phi, strain).value;
        close(c.viscous_number(strain, p), iv, 1e-12, "I_v");
    }

    #[test]
    fn regularised_paper_gap_is_the_printed_one_below_the_onset_and_smooth_above() {
        let (eta, phi_c, strain): (f64, f64, f64) = (0.0958, 0.585, 0.1);
        // Exactly the printed (2.15) below φc - 0.01.
        for phi in [0.3f64, 0.5, 0.56, 0.574, 0.575 - 1e-12] {
            let printed = eta * strain * (1.0 - phi_c / phi).powi(-2);
            let p = p_inf_paper(eta, phi_c, phi, strain).value;
            assert!(
                (p / printed - 1.0).abs() < 1e-12,
                "φ {phi}: {p} vs {printed}"
            );
        }
        // C¹ at the onset.
        let (below, above) = (paper_gap(PAPER_ONSET - 1e-9), paper_gap(PAPER_ONSET + 1e-9));
        assert!((below.0 - above.0).abs() < 1e-8 && (below.1 - above.1).abs() < 1e-6);
        // Finite, increasing in φ, bounded by the floor above φc.
        let mut last = 0.0;
        for k in 0..200 {
            let phi = 0.57 + k as f64 * 2.5e-4;
            let p = p_inf_paper(eta, phi_c, phi, strain).value;
            assert!(p.is_finite() && p > last, "φ {phi}");
            assert!(p <= eta * strain * (phi / GAP_FLOOR).powi(2));
            last = p;
        }
        // At φc the coefficient is ~2e4, not the 3.4e5 of a cut at 1e-3.
        let c = p_inf_paper(eta, phi_c, phi_c, strain).value / (eta * strain);
        assert!(c > 1e4 && c < 3e4, "{c}");
    }

    proptest! {
        #[test]
        fn partials(phi in 0.0f64..0.62, strain in 0.0f64..1.0, pss in 0.0f64..5.0, paper in proptest::bool::ANY) {
            let mut c = Closures::montella2021();
            if paper {
                c.shear_pressure = crate::closures::Form::Paper;
            }
            let s = c.shear_pressure_source(phi, strain, pss);
            prop_assert!(c.p_inf(phi, strain).value >= 0.0);
            if phi > 1e-3 && (0.62 - phi - GAP_FLOOR).abs() > 1e-4 && (0.585 - phi - PAPER_ONSET).abs() > 1e-4 {
                close(s.d_phi, fd(|x| c.shear_pressure_source(x, strain, pss).value, phi), 1e-4, "d_phi");
            }
            if strain > 1e-4 {
                close(s.d_strain, fd(|x| c.shear_pressure_source(phi, x, pss).value, strain), 1e-5, "d_strain");
            }
            // The source is linear in p_ss, so a long step is exact, while a
            // short one loses the derivative in the round-off of a source of
            // up to 1e4 Pa/s near φ_rcp (seen: 5e-7 relative at h = 1e-6).
            let h = 1e-2 * pss.max(1.0);
            close(s.d_p_ss, fd_step(|x| c.shear_pressure_source(phi, strain, x).value, pss, h), 1e-6, "d_pss");
        }
    }
}
