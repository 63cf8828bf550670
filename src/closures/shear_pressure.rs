//! Shear-induced particle pressure p_ss.
//!
//! Steady value, with φ_ref = φ_mG = 0.62 (SedFoam, default) or φ_ref = φc
//! (paper eq. 2.15, where ρf νf ‖D‖ (1 - φc/φ)^-2 = ρf νf ‖D‖ [φ/(φc - φ)]²):
//!   p_∞ = ρf νf ‖D‖ [φ / max(φ_ref - φ, 1e-3)]²
//! Relaxation, eq. (2.23) with dγ/dt = ‖D‖:
//!   ∂p_ss/∂t + u^s·∇p_ss = K2 φ ‖D‖ (p_∞ - p_ss),   then p_ss ≥ 0.

/// Floor on φ_ref - φ (SedFoam's bound; makes the paper form finite for φ ≥ φc).
pub const GAP_FLOOR: f64 = 1e-3;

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

/// p_∞(φ, ‖D‖) with the given reference packing fraction.
pub fn p_inf(eta_f: f64, phi_ref: f64, phi: f64, strain: f64) -> PInf {
    let phi = phi.max(0.0);
    let raw_gap = phi_ref - phi;
    let gap = raw_gap.max(GAP_FLOOR);
    let q = phi / gap;
    let dq = if raw_gap > GAP_FLOOR {
        1.0 / gap + phi / (gap * gap)
    } else {
        1.0 / gap
    };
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

    proptest! {
        #[test]
        fn partials(phi in 0.0f64..0.62, strain in 0.0f64..1.0, pss in 0.0f64..5.0) {
            let c = Closures::montella2021();
            let s = c.shear_pressure_source(phi, strain, pss);
            prop_assert!(c.p_inf(phi, strain).value >= 0.0);
            if phi > 1e-3 && (0.62 - phi - GAP_FLOOR).abs() > 1e-4 {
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
