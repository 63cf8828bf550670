//! Contact (enduring-contact) pressure, eq. (2.18) of Montellà et al. (2021):
//!
//! p_c = E max(φ - φ_pl, 0)^3 / max(φ_rcp - φ, g_min)^5
//!
//! with the SedFoam floor g_min = 1e-3 on the gap to random close packing. It
//! is zero below the plastic fraction φ_pl and stiff near φ_rcp: its gradient
//! acting on φ is what makes the bed-normal problem a stiff consolidation
//! equation, so the solver treats it implicitly through the partials below.

/// Parameters of eq. (2.18).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactPressure {
    /// Elastic modulus E \[Pa\].
    pub e_modulus: f64,
    /// Random close packing φ_rcp [-].
    pub phi_rcp: f64,
    /// Floor on φ_rcp - φ [-].
    pub gap_floor: f64,
}

/// Contact pressure and its partial derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pc {
    /// p_c \[Pa\].
    pub value: f64,
    /// ∂p_c/∂φ \[Pa\].
    pub d_phi: f64,
    /// ∂p_c/∂φ_pl \[Pa\].
    pub d_phi_pl: f64,
}

impl ContactPressure {
    /// Evaluates eq. (2.18).
    pub fn eval(&self, phi: f64, phi_pl: f64) -> Pc {
        let excess = phi - phi_pl;
        if excess <= 0.0 {
            return Pc {
                value: 0.0,
                d_phi: 0.0,
                d_phi_pl: 0.0,
            };
        }
        let raw_gap = self.phi_rcp - phi;
        let gap = raw_gap.max(self.gap_floor);
        let inv_gap5 = gap.powi(-5);
        let value = self.e_modulus * excess.powi(3) * inv_gap5;
        let d_excess = 3.0 * self.e_modulus * excess * excess * inv_gap5;
        let d_gap_term = if raw_gap > self.gap_floor {
            5.0 * value / gap
        } else {
            0.0
        };
        Pc {
            value,
            d_phi: d_excess + d_gap_term,
            d_phi_pl: -d_excess,
        }
    }

    /// The fraction φ ≥ φ_pl at which p_c(φ, φ_pl) = p, by bisection.
    ///
    /// p_c is strictly increasing in φ on (φ_pl, 1), so the root is unique.
    pub fn invert(&self, p: f64, phi_pl: f64) -> f64 {
        if p <= 0.0 {
            return phi_pl;
        }
        let mut lo = phi_pl;
        let mut hi = 1.0;
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.eval(mid, phi_pl).value < p {
                lo = mid;
            } else {
                hi = mid;
            }
            if hi - lo <= 1e-15 {
                break;
            }
        }
        0.5 * (lo + hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closures::testing::{close, fd};
    use proptest::prelude::*;

    const PC: ContactPressure = ContactPressure {
        e_modulus: 0.2,
        phi_rcp: 0.625,
        gap_floor: 1e-3,
    };

    #[test]
    fn matches_sedfoam_bottom_of_dense_deposit() {
        // SedFoam's dense deposit: φ = 0.5936, φ_pl = 0.575 gives p_c = 42.2 Pa.
        let pc = PC.eval(0.5936, 0.575);
        assert!((pc.value - 42.2).abs() < 0.2, "{}", pc.value);
        assert!((pc.d_phi - 1.35e4).abs() < 0.05e4, "{}", pc.d_phi);
    }

    #[test]
    fn zero_below_plastic_fraction() {
        assert_eq!(PC.eval(0.55, 0.575).value, 0.0);
        assert_eq!(PC.eval(0.575, 0.575).value, 0.0);
    }

    #[test]
    fn inverse_round_trips() {
        for &p in &[1e-3, 0.5, 42.0, 1e4] {
            let phi = PC.invert(p, 0.52);
            close(PC.eval(phi, 0.52).value, p, 1e-10, "invert");
        }
    }

    proptest! {
        #[test]
        fn increasing_in_phi_and_decreasing_in_phi_pl(
            phi in 0.30f64..0.624, phi_pl in 0.48f64..0.585, dphi in 1e-5f64..1e-3
        ) {
            let a = PC.eval(phi, phi_pl);
            let b = PC.eval(phi + dphi, phi_pl);
            prop_assert!(b.value >= a.value);
            prop_assert!(a.value >= 0.0);
            prop_assert!(PC.eval(phi, phi_pl + dphi).value <= a.value);
            if phi > phi_pl {
                prop_assert!(b.value > a.value);
            }
        }

        #[test]
        fn partials_match_finite_differences(phi in 0.50f64..0.62, phi_pl in 0.48f64..0.585) {
            prop_assume!(phi - phi_pl > 1e-3);
            let pc = PC.eval(phi, phi_pl);
            close(pc.d_phi, fd(|x| PC.eval(x, phi_pl).value, phi), 1e-5, "dphi");
            close(pc.d_phi_pl, fd(|x| PC.eval(phi, x).value, phi_pl), 1e-5, "dphi_pl");
        }
    }
}
