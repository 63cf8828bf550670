//! Friction law and frictional viscosity of the solid phase.
//!
//! μ(I_v) = μs + Δμ I_v / (I0 + I_v)                                  eq. (2.10)
//! I_v    = ρf νf ‖D^s‖ / P                                           eq. (2.8)
//! ν^s    = min( μ(I_v) P / (ρs sqrt(‖D^s‖² + λr²)), ν_max )          eq. (2.13)
//!
//! The solid stress is τ^s = 2 ρs ν^s dev(D^s), which gives τ_xy = μ P in
//! simple shear. The cap ν_max is not in the paper; it is in SedFoam and sets
//! the creep rate of a dense bed below yield (docs/MODEL.md §3.3), so it is kept as a
//! parameter.

use super::Material;

/// Rheological coefficients of the μ(I_v) law (paper table 3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rheology {
    /// Static friction coefficient μs.
    pub mu_s: f64,
    /// Friction increment Δμ = μ2 - μs.
    pub delta_mu: f64,
    /// Reference viscous number I0.
    pub i0: f64,
    /// Critical (quasi-static) volume fraction φc.
    pub phi_c: f64,
}

impl Rheology {
    /// The "present model" coefficients of table 3.
    pub const MONTELLA2021: Rheology = Rheology {
        mu_s: 0.425,
        delta_mu: 0.34,
        i0: 0.004,
        phi_c: 0.585,
    };
    /// Chèvremont et al. (2019), table 3.
    pub const CHEVREMONT2019: Rheology = Rheology {
        mu_s: 0.36,
        delta_mu: 0.34,
        i0: 0.0133,
        phi_c: 0.585,
    };

    /// μ(I_v), eq. (2.10).
    pub fn mu(&self, iv: f64) -> f64 {
        self.mu_s + self.delta_mu * iv / (self.i0 + iv)
    }

    /// Critical (steady-shear) packing φ_∞(I_v) = φc / (1 + √I_v), eq. (2.14).
    pub fn phi_inf(&self, iv: f64) -> f64 {
        self.phi_c / (1.0 + iv.sqrt())
    }

    /// dμ/dI_v.
    pub fn dmu_div(&self, iv: f64) -> f64 {
        let s = self.i0 + iv;
        self.delta_mu * self.i0 / (s * s)
    }

    /// Solves μ(I_v) = ratio for I_v; `None` if ratio is outside [μs, μs + Δμ).
    pub fn inverse_mu(&self, ratio: f64) -> Option<f64> {
        let x = (ratio - self.mu_s) / self.delta_mu;
        if !(0.0..1.0).contains(&x) {
            return None;
        }
        Some(self.i0 * x / (1.0 - x))
    }
}

/// Frictional viscosity and its partials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Viscosity {
    /// ν^s [m^2 s^-1].
    pub value: f64,
    /// ∂ν^s/∂‖D‖ [m^2].
    pub d_strain: f64,
    /// ∂ν^s/∂P [m^2 s^-1 Pa^-1].
    pub d_p: f64,
    /// Whether the ν_max cap is active.
    pub capped: bool,
}

/// Eq. (2.13) with the ν_max cap. `strain` is ‖D^s‖ ≥ 0, `p` the particle
/// pressure (already floored at P_min).
pub fn solid_viscosity(
    rheology: &Rheology,
    material: &Material,
    lambda_r: f64,
    nu_max: f64,
    strain: f64,
    p: f64,
) -> Viscosity {
    let eta = material.eta_f();
    let s = (strain * strain + lambda_r * lambda_r).sqrt();
    let iv = eta * strain / p;
    let mu = rheology.mu(iv);
    let raw = mu * p / (material.rho_s * s);
    if raw >= nu_max {
        return Viscosity {
            value: nu_max,
            d_strain: 0.0,
            d_p: 0.0,
            capped: true,
        };
    }
    let dmu = rheology.dmu_div(iv);
    Viscosity {
        value: raw,
        d_strain: eta * dmu / (material.rho_s * s) - raw * strain / (s * s),
        d_p: (mu - iv * dmu) / (material.rho_s * s),
        capped: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closures::Closures;
    use crate::closures::testing::{close, fd};
    use proptest::prelude::*;

    #[test]
    fn simple_shear_stress_is_mu_p_above_the_cap_rate() {
        let c = Closures::montella2021();
        let (gamma, p) = (0.3, 20.0);
        let nu = c.solid_viscosity(gamma, p);
        assert!(!nu.capped);
        let tau = c.material.rho_s * nu.value * gamma;
        let iv = c.viscous_number(gamma, p);
        close(tau, c.rheology.mu(iv) * p, 1e-9, "tau = mu P");
    }

    #[test]
    fn cap_holds_at_rest() {
        let c = Closures::montella2021();
        let nu = c.solid_viscosity(0.0, 42.0);
        assert!(nu.capped);
        assert_eq!(nu.value, c.nu_max);
    }

    #[test]
    fn inverse_mu_round_trips() {
        let r = Rheology::MONTELLA2021;
        let iv = r.inverse_mu(0.466).unwrap();
        close(r.mu(iv), 0.466, 1e-12, "mu(inverse)");
        assert!(r.inverse_mu(0.4).is_none());
        assert!(r.inverse_mu(0.8).is_none());
    }

    proptest! {
        #[test]
        fn mu_is_monotone_and_bounded(a in 0.0f64..10.0, b in 0.0f64..10.0) {
            for r in [Rheology::MONTELLA2021, Rheology::CHEVREMONT2019] {
                let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                prop_assert!(r.mu(lo) <= r.mu(hi));
                prop_assert!(r.mu(lo) >= r.mu_s);
                prop_assert!(r.mu(hi) < r.mu_s + r.delta_mu);
                prop_assert!(r.dmu_div(lo) > 0.0);
            }
        }

        #[test]
        fn viscosity_partials_match_finite_differences(
            strain in 1e-4f64..10.0, p in 1e-3f64..100.0
        ) {
            let c = Closures::montella2021();
            let nu = c.solid_viscosity(strain, p);
            prop_assume!(!nu.capped && !c.solid_viscosity(strain * 0.999, p * 1.001).capped);
            close(nu.d_strain, fd(|x| c.solid_viscosity(x, p).value, strain), 1e-5, "d_strain");
            close(nu.d_p, fd(|x| c.solid_viscosity(strain, x).value, p), 1e-5, "d_p");
        }

        #[test]
        fn shear_stress_increases_with_rate(p in 1e-2f64..100.0, g in 1e-6f64..1.0) {
            let c = Closures::montella2021();
            let tau = |x: f64| c.solid_viscosity(x, p).value * x;
            prop_assert!(tau(g * 1.01) > tau(g));
        }
    }
}
