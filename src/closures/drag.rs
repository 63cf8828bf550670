//! Interphase drag, F_d = β_d (u^f - u^s) per unit mixture volume.
//!
//! SedFoam (Ergun–Gidaspow, default):
//!   β_d = 150 φ² ρf νf / ((1-φ) d²) + 1.75 φ ρf |u^f - u^s| / d
//! Paper, eq. (2.6), β_d = (1-φ) ρf νf / k:
//!   β_d = 150 φ ρf νf / ((1-φ) d²) + 1.75 ρf |u^f - u^s| / ((1-φ) d)
//! Both are divided by the permeability factor f_k (paper §3.3.3: k × f_k).

use super::{Form, MIN_FLUID_FRACTION, Material};

/// Drag coefficient and its partials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drag {
    /// β_d [kg m^-3 s^-1].
    pub value: f64,
    /// ∂β_d/∂φ.
    pub d_phi: f64,
    /// ∂β_d/∂|u^f - u^s| [kg m^-4].
    pub d_slip: f64,
}

/// β_d(φ, |u^f - u^s|) for the chosen form. Negative φ (round-off in empty
/// cells) is treated as zero.
pub fn drag(form: Form, m: &Material, permeability_factor: f64, phi: f64, slip: f64) -> Drag {
    let phi = phi.max(0.0);
    let beta = (1.0 - phi).max(MIN_FLUID_FRACTION);
    let viscous = 150.0 * m.eta_f() / (m.d * m.d);
    let inertial = 1.75 * m.rho_f / m.d;
    let scale = 1.0 / permeability_factor;
    match form {
        Form::Sedfoam => {
            let value = viscous * phi * phi / beta + inertial * phi * slip;
            let d_phi = viscous * phi * (2.0 * beta + phi) / (beta * beta) + inertial * slip;
            Drag {
                value: value * scale,
                d_phi: d_phi * scale,
                d_slip: inertial * phi * scale,
            }
        }
        Form::Paper => {
            let value = viscous * phi / beta + inertial * slip / beta;
            let d_phi = viscous / (beta * beta) + inertial * slip / (beta * beta);
            Drag {
                value: value * scale,
                d_phi: d_phi * scale,
                d_slip: inertial / beta * scale,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closures::Closures;
    use crate::closures::testing::{close, fd, fd_step};
    use proptest::prelude::*;

    #[test]
    fn sedfoam_value_at_dense_bed() {
        // SedFoam's drag: at φ = 0.59, φβK ≈ 4.8e8 kg m^-3 s^-1.
        let c = Closures::montella2021();
        let b = c.drag(0.59, 0.0).value;
        assert!((b / 4.8e8 - 1.0).abs() < 0.02, "{b:e}");
    }

    #[test]
    fn paper_viscous_part_is_larger_by_one_over_phi() {
        let c = Closures::montella2021();
        let m = c.material;
        let s = drag(Form::Sedfoam, &m, 1.0, 0.59, 0.0).value;
        let p = drag(Form::Paper, &m, 1.0, 0.59, 0.0).value;
        close(p * 0.59, s, 1e-12, "factor phi");
    }

    #[test]
    fn permeability_factor_divides() {
        let m = Closures::montella2021().material;
        let a = drag(Form::Sedfoam, &m, 1.0, 0.58, 1e-5).value;
        let b = drag(Form::Sedfoam, &m, 0.2, 0.58, 1e-5).value;
        close(b, 5.0 * a, 1e-12, "1/f_k");
    }

    proptest! {
        #[test]
        fn positive_increasing_and_differentiable(
            phi in 1e-3f64..0.62, slip in 0.0f64..1e-2, paper in proptest::bool::ANY
        ) {
            let m = Closures::montella2021().material;
            let form = if paper { Form::Paper } else { Form::Sedfoam };
            let d = drag(form, &m, 1.0, phi, slip);
            prop_assert!(d.value > 0.0);
            prop_assert!(d.d_phi > 0.0);
            prop_assert!(drag(form, &m, 1.0, phi * 1.01, slip).value > d.value);
            close(d.d_phi, fd(|x| drag(form, &m, 1.0, x, slip).value, phi), 1e-5, "d_phi");
            if slip > 1e-6 {
                // β is affine in the slip, so a large step is exact and avoids cancellation.
                close(d.d_slip, fd_step(|x| drag(form, &m, 1.0, phi, x).value, slip, 0.5 * slip), 1e-8, "d_slip");
            }
        }
    }
}
