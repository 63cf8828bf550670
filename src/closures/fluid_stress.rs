//! Fluid-phase stress τ^f = 2 η_eff dev(D^f).
//!
//! SedFoam (Boyer et al., default), with φ_mG = 0.62:
//!   η_eff = ρf νf [1 + 2.5 φ / (1 - min(φ/φ_mG, 0.99))]
//! Paper, eq. (2.7), with I_v from eq. (2.8):
//!   η_eff = ρf νf (1 - φ) (1 + 2.5 φ I_v^{-1/2})
//! The paper form diverges as the solid strain rate vanishes; I_v is evaluated
//! with the regularised rate sqrt(‖D^s‖² + λr²) of eq. (2.13). Both forms are
//! capped at ρf ν_max, like every effective viscosity in SedFoam.

use super::{Form, Material};

/// Largest φ/φ_mG used in SedFoam's Boyer form (a factor-100 bound).
const BOYER_RATIO_CAP: f64 = 0.99;

/// Effective fluid viscosity and its partials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FluidViscosity {
    /// η_eff [Pa s].
    pub value: f64,
    /// ∂η_eff/∂φ [Pa s].
    pub d_phi: f64,
    /// ∂η_eff/∂‖D^s‖ [Pa s^2] (paper form only).
    pub d_strain: f64,
    /// ∂η_eff/∂P \[s\] (paper form only).
    pub d_p: f64,
}

#[allow(clippy::too_many_arguments)]
pub fn fluid_viscosity(
    form: Form,
    m: &Material,
    phi_mg: f64,
    lambda_r: f64,
    nu_max: f64,
    phi: f64,
    solid_strain: f64,
    p: f64,
) -> FluidViscosity {
    let eta = m.eta_f();
    let phi = phi.max(0.0);
    let cap = m.rho_f * nu_max;
    let out = match form {
        Form::Sedfoam => {
            let ratio = phi / phi_mg;
            let (denom, d_denom) = if ratio < BOYER_RATIO_CAP {
                (1.0 - ratio, -1.0 / phi_mg)
            } else {
                (1.0 - BOYER_RATIO_CAP, 0.0)
            };
            FluidViscosity {
                value: eta * (1.0 + 2.5 * phi / denom),
                d_phi: eta * 2.5 * (denom - phi * d_denom) / (denom * denom),
                d_strain: 0.0,
                d_p: 0.0,
            }
        }
        Form::Paper => {
            let s = (solid_strain * solid_strain + lambda_r * lambda_r).sqrt();
            let r = (p / (eta * s)).sqrt();
            let bracket = 1.0 + 2.5 * phi * r;
            let common = eta * (1.0 - phi) * 2.5 * phi;
            FluidViscosity {
                value: eta * (1.0 - phi) * bracket,
                d_phi: eta * (-bracket + (1.0 - phi) * 2.5 * r),
                d_strain: common * (-0.5 * r / s) * (solid_strain / s),
                d_p: common * 0.5 * r / p,
            }
        }
    };
    if out.value > cap {
        FluidViscosity {
            value: cap,
            d_phi: 0.0,
            d_strain: 0.0,
            d_p: 0.0,
        }
    } else {
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closures::Closures;
    use crate::closures::testing::{close, fd};
    use proptest::prelude::*;

    #[test]
    fn sedfoam_bracket_at_059() {
        // SedFoam's Boyer viscosity: at φ = 0.59 the bracket is 31.5.
        let c = Closures::montella2021();
        let v = c.fluid_viscosity(0.59, 0.0, 1.0).value / c.material.eta_f();
        assert!((v - 31.5).abs() < 0.1, "{v}");
    }

    #[test]
    fn pure_fluid_limit() {
        let c = Closures::montella2021();
        close(
            c.fluid_viscosity(0.0, 0.1, 1.0).value,
            c.material.eta_f(),
            1e-14,
            "eta",
        );
    }

    proptest! {
        #[test]
        fn partials_match_finite_differences(
            phi in 0.01f64..0.6, strain in 1e-3f64..1.0, p in 0.1f64..50.0, paper in proptest::bool::ANY
        ) {
            let mut c = Closures::montella2021();
            c.fluid_stress = if paper { Form::Paper } else { Form::Sedfoam };
            let v = c.fluid_viscosity(phi, strain, p);
            prop_assume!(v.value < c.material.rho_f * c.nu_max * 0.99);
            prop_assert!(v.value > 0.0);
            close(v.d_phi, fd(|x| c.fluid_viscosity(x, strain, p).value, phi), 1e-5, "d_phi");
            if paper {
                close(v.d_strain, fd(|x| c.fluid_viscosity(phi, x, p).value, strain), 1e-5, "d_strain");
                close(v.d_p, fd(|x| c.fluid_viscosity(phi, strain, x).value, p), 1e-5, "d_p");
            }
        }
    }
}
